"""Resumable grids: a result file is reused only while the settings that made it are unchanged.

A long study also keeps its results table and the report's context in OUT/data/, from which
`--from-table` rebuilds its report (`committed_data`).

Each result is stored as `{"key": ..., ...}`, the key a hash of every setting it depends on (an
algorithm's settings with its defaults filled in, so a changed default makes a result stale).
`pipelines.studies.policy_quality` and `pipelines.studies.experiment` both skip work this way.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import pandas as pd

from pipelines.run.artifacts import write_json, write_table
from sepsis_rl.errors import UserInputError
from sepsis_rl.policy.registry import ALGORITHMS


def settings_key(settings: Any) -> str:
    """sha256 of the settings as sorted JSON."""
    return hashlib.sha256(json.dumps(settings, sort_keys=True, default=str).encode()).hexdigest()


def stored_if_current(path: Path, key: str) -> dict[str, Any] | None:
    """The stored payload at `path` when it was made with `key`, else None (absent or stale)."""
    if not path.is_file():
        return None
    payload = json.loads(path.read_text())
    return payload if payload.get("key") == key else None


def resolved_algo_settings(algo: str, algo_config: dict[str, Any]) -> dict[str, Any]:
    """The algorithm's settings with its defaults filled in."""
    return ALGORITHMS[algo].config_class.model_validate(algo_config).model_dump(mode="json")


def commit_data(out: Path, table: str, frame: pd.DataFrame, context: str, stored: dict[str, Any]) -> None:
    """A long study's results table and the report's context into OUT/data/ (`committed_data`
    reads them back)."""
    write_table(out / "data" / table, frame)
    write_json(out / "data" / context, stored)


def made_by(command: str, data_command: str | None, subject: str) -> str | None:
    """The report's line naming the long run that made its tables (`subject`, e.g. "Its results
    table, in [data/](data/), comes from"), where that differs from the command heading it."""
    if not data_command or data_command == command:
        return None
    return f"{subject} `{data_command}` (a long run)."


def committed_data(out: Path, table: str, context: str) -> tuple[Path, dict[str, Any]]:
    """A long study's results table OUT/data/<table> and its stored context OUT/data/<context>
    (JSON), what `--from-table` rebuilds the report from; a one-line error names a missing file."""
    paths = [out / "data" / name for name in (table, context)]
    for path in paths:
        if not path.is_file():
            raise UserInputError(f"{path}: missing (make it with the study's run: drop --from-table)")
    return paths[0], json.loads(paths[1].read_text())
