"""`status`: what a run folder holds, from its manifest alone (nothing is written).

Each stage run (the latest of each stage and outputs) with the settings that tell it apart, its
seed and when it finished; whether it is stale: an input it read has changed or gone since (its
hash in the manifest no longer matches), or it read the outputs of a stage that is stale; and the
next command to run: the earliest stale stage again, else the first pipeline stage not yet run.
The table fits 100 columns (long settings wrap in their column, why a stage is stale goes on its
own lines) and shows the steps each training stage ran.
The manifest's paths are relative to the run folder (`record_stage`), so a copied or moved run
reports its own files, from any working directory. It takes no
lock: it can look at a run while a stage writes it, and names that stage.
"""

from __future__ import annotations

import json
import os
import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipelines.run.artifacts import RunFolder, file_sha256, read_manifest, resolve_manifest_path
from pipelines.stages.config import StatusConfig

PIPELINE = ("preprocess", "fit-reward", "relabel", "train-policy", "evaluate")
WIDTH = 100  # the stage table fits a terminal this wide
COLUMN_GAP = "  "
# the config fields that tell two runs of a stage apart, as the flags that set them
IDENTITY = {
    "preprocess": {"input": "--input", "format": "--format", "columns": "--columns"},
    "fit-reward": {"method": "--method", "steps": "--steps"},
    "train-policy": {
        "algo": "--algo",
        "reward": "--reward",
        "seeds": "--seeds",
        "steps": "--steps",
        "name": "--name",
    },
    "evaluate": {"name": "--name", "policies": "--policy"},
    "maze": {"methods": "--method", "maze": "--maze"},
    "recommend": {"policy": "--policy", "input": "--input", "out": "--out"},
    "cohort": {"out": "--out"},
    "simulate": {"policy": "--policy"},
    "export": {"split": "--split", "reward": "--reward", "format": "--format", "out": "--out"},
}


@dataclass(frozen=True)
class StageRun:
    stage: str
    settings: dict[str, Any]  # the IDENTITY fields that are set
    seed: int | None
    finished_at: str
    stale: str | None  # why, or None when current
    upstream: bool  # stale only because a stage it read from is
    outputs: list[str]

    def command(self, root: Path) -> str:
        flags = IDENTITY.get(self.stage, {})
        parts = [f"sepsis-rl {self.stage} --run {root}"]
        for key, value in self.settings.items():
            shown = ",".join(map(str, value)) if isinstance(value, list) else value
            parts.append(f"{flags[key]} {shown}")
        return " ".join(parts)


def run_status(config: StatusConfig, run: RunFolder, quiet: bool = False) -> str:
    runs = stage_runs(run)
    lines = [f"run {run.root}: {len(runs)} stage run(s) in its {run.manifest.name}"]
    holder = running_command(run)
    if holder is not None:
        lines.append(
            f"running now: `{holder['command']}` (pid {holder['pid']}, since {holder['started_at']})"
        )
    if runs:
        lines += _table(runs)
    lines.append(f"next: {next_command(run, runs)}")
    return "\n".join(lines)


def _table(runs: list[StageRun]) -> list[str]:
    """One row per stage run within `WIDTH` columns: the settings wrap inside their column, and why
    a stage is stale goes on lines of its own below it."""
    header = ("stage", "settings", "seed", "finished (UTC)", "status")
    rows = [
        (
            entry.stage,
            " ".join(f"{key}={_shown(value)}" for key, value in entry.settings.items()) or "-",
            "-" if entry.seed is None else str(entry.seed),
            entry.finished_at.replace("T", " ")[:16],  # to the minute: 2026-12-16 19:20
            "current" if entry.stale is None else "stale (upstream)" if entry.upstream else "stale",
        )
        for entry in runs
    ]
    widths = [max(len(row[column]) for row in [header, *rows]) for column in range(len(header))]
    others = sum(widths) - widths[1] + len(COLUMN_GAP) * (len(header) - 1)
    widths[1] = max(min(widths[1], WIDTH - others), len(header[1]))
    lines = []
    for row, entry in zip([header, *rows], [None, *runs]):
        settings = textwrap.wrap(row[1], widths[1], break_on_hyphens=False)
        for index, part in enumerate(settings):
            cells = (row[0], part, *row[2:]) if index == 0 else ("", part, "", "", "")
            lines.append(COLUMN_GAP.join(cell.ljust(width) for cell, width in zip(cells, widths)).rstrip())
        if entry is not None and entry.stale is not None:
            lines += textwrap.wrap(
                f"why: {entry.stale}", WIDTH, initial_indent="    ", subsequent_indent="      "
            )
    return lines


def running_command(run: RunFolder) -> dict[str, Any] | None:
    """The command holding `DIR/.lock` (pid, command, started_at), if its process is alive."""
    try:
        holder = json.loads(run.lock_file.read_text())
        os.kill(int(holder["pid"]), 0)
    except (OSError, ValueError, KeyError, TypeError):  # no lock, unreadable, or its process is gone
        return None
    return holder


def stage_runs(run: RunFolder) -> list[StageRun]:
    """The latest entry of each (stage, outputs) in manifest order, each with its staleness."""
    entries = read_manifest(run)["stages"]
    latest = {(entry["stage"], tuple(entry["outputs"])): entry for entry in entries}
    runs: list[StageRun] = []
    for entry in sorted(latest.values(), key=entries.index):
        stale, upstream = _changed_input(run, entry), False
        if stale is None:
            source = next((earlier for earlier in runs if earlier.stale and _reads(entry, earlier)), None)
            if source is not None:
                stale, upstream = f"reads the outputs of {source.stage}, which is stale", True
        identity = IDENTITY.get(entry["stage"], {})
        config = entry.get("config") or {}
        runs.append(
            StageRun(
                stage=entry["stage"],
                settings={key: config[key] for key in identity if config.get(key) not in (None, [])},
                seed=entry.get("seed"),
                finished_at=entry.get("finished_at", "?"),
                stale=stale,
                upstream=upstream,
                outputs=list(entry["outputs"]),
            )
        )
    return runs


def next_command(run: RunFolder, runs: list[StageRun]) -> str:
    stale = [entry for entry in runs if entry.stale and not entry.upstream]
    if stale:
        return f"{stale[0].command(run.root)}  (rerun: it is stale)"
    done = {entry.stage for entry in runs}
    missing = [stage for stage in PIPELINE if stage not in done]
    if missing:
        return f"sepsis-rl {missing[0]} --run {run.root}"
    return f"nothing: every stage is current (reports under {run.eval})"


def _changed_input(run: RunFolder, entry: dict[str, Any]) -> str | None:
    for stored, digest in entry.get("inputs", {}).items():
        path = resolve_manifest_path(run, stored)
        if not path.is_file():
            return f"{path} is gone"
        if file_sha256(path) != digest:
            return f"{path} changed since it ran"
    return None


def _reads(entry: dict[str, Any], earlier: StageRun) -> bool:
    """Whether `entry` read a file that `earlier` wrote (an output file, or one inside an output folder)."""
    return any(
        path == output or path.startswith(output.rstrip("/") + "/")
        for path in entry.get("inputs", {})
        for output in earlier.outputs
    )


def _shown(value: Any) -> str:
    return ",".join(map(str, value)) if isinstance(value, list) else str(value)
