"""`sepsis-rl simulate`."""

import json
from typing import Any

from cli.common import echo_summary
from cli.options import stage_command
from pipelines.stages.config import SimulateConfig


def _json_line(summary: dict[str, Any]) -> None:
    echo_summary(json.dumps(summary))


simulate = stage_command(
    SimulateConfig,
    "pipelines.stages.simulate:run_simulate",
    section="simulate",
    flags=["policy", "patients", "gamma"],
    summary=_json_line,
    doc="""Closed-loop ground truth: a policy's true mortality on the simulator, as a JSON line.

    A policy folder is read with DIR/data/transform.json (from `sepsis-rl preprocess --run DIR`).
    """,
)
