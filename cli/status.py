"""`sepsis-rl status`."""

from cli.options import stage_command
from pipelines.status import StatusConfig, run_status

status = stage_command(
    StatusConfig,
    run_status,
    section=None,
    flags=[],
    shared=("run",),
    doc="""Show the stages a run folder holds (settings, seed, when), which are stale (an input
    changed after the stage read it) and the next command to run. Reads DIR/manifest.json only.""",
)
