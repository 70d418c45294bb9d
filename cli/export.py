"""`sepsis-rl export`."""

from cli.options import stage_command
from pipelines.stages.config import ExportConfig
from pipelines.stages.export import run_export

export = stage_command(
    ExportConfig,
    run_export,
    section="export",
    flags=["split", "reward", "format", "out"],
    shared=("run", "config", "quiet"),
    doc="""Write one split's trajectory table as transitions (observations, actions, rewards,
    terminals, timeouts) for d3rlpy (ReplayBuffer.load), numpy (.npz) or a spreadsheet (.csv).""",
)
