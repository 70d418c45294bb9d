"""Resumable grids: a result file is reused only while the settings that made it are unchanged.

Each result is stored as `{"key": ..., ...}`, the key a hash of every setting it depends on (an
algorithm's settings with its defaults filled in, so a changed default makes a result stale).
`pipelines.studies.policy_quality` and `pipelines.studies.experiment` both skip work this way.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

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
