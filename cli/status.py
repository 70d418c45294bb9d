"""`sepsis-rl status`: read-only, so it takes no run lock (it shows the command that holds one)."""

from cli.common import RunOption, echo_summary, guarded
from pipelines.run.artifacts import DEFAULT_RUN, RunFolder
from pipelines.stages.config import StatusConfig
from pipelines.stages.status import run_status


@guarded
def status(run: RunOption = DEFAULT_RUN) -> None:
    """Show the stages a run folder holds (settings, seed, when), which are stale (an input
    changed after the stage read it) and the next command to run. Reads DIR/manifest.json only."""
    echo_summary(run_status(StatusConfig(), RunFolder(run)))
