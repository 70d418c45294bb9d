"""What a benchmark report says about the machine's load while it ran, and how a report of
several parts is written."""

from __future__ import annotations

import os
from pathlib import Path

from pipelines.run.artifacts import write_text


def shared_note(load: float) -> str:
    """That other jobs shared the machine, so absolute times are pessimistic: only when the load
    average `load` is above the core count (else nothing)."""
    if load <= (os.cpu_count() or 1):
        return ""
    return " (above the core count: other jobs shared the machine, so absolute times are pessimistic)"


def load_note(when: str) -> str:
    """The 1-minute load average `when` (e.g. "at the end"), with `shared_note`."""
    load = os.getloadavg()[0]
    return f"1-minute load average {load:.1f} {when}" + shared_note(load)


def write_sections(out: Path, title: str, script: str, headings: dict[str, str], run_part, part: str) -> None:
    """Write the report `out` of benchmarks/`script` in sections, one a part: the part(s) `part`
    names (all: every one) are run (`run_part(name)` -> its section's markdown), every other
    section is kept from the report as it was, found by its heading's start."""
    previous = out.read_text().split("\n## ")[1:] if out.is_file() else []
    sections = []
    for name, heading in headings.items():
        if part in ("all", name):
            sections.append(run_part(name))
        else:
            kept = [section for section in previous if section.startswith(heading)]
            sections.append("## " + kept[0].rstrip("\n") + "\n" if kept else "")
    text = "\n".join(
        [
            f"# {title}",
            "",
            f"Regenerate: `.venv/bin/python benchmarks/{script}` (every part; each section gives the "
            "command that reruns it alone, keeping the others)",
            "",
            *(section for section in sections if section),
        ]
    )
    print(text)
    write_text(out, text)
