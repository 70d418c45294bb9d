"""What a benchmark report says about the machine's load while it ran."""

from __future__ import annotations

import os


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
