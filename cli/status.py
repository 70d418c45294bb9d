"""`sepsis-rl status`: read-only, so it takes no run lock (it shows the command that holds one)."""

from cli.common import DEFAULT_RUN, RunOption, echo_summary, guarded
from pipelines.stages.config import StatusConfig


@guarded
def status(run: RunOption = DEFAULT_RUN) -> None:
    """Show the stages a run folder holds, which are stale, and the next command to run.
    Each stage with its settings, seed and time; stale: an input changed after the stage read it.
    Reads DIR/manifest.json only."""
    from pipelines.run.artifacts import RunFolder
    from pipelines.stages.status import run_status

    echo_summary(run_status(StatusConfig(), RunFolder(run)))
