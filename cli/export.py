"""`sepsis-rl export`."""

from cli.options import stage_command
from pipelines.stages.config import ExportConfig

export = stage_command(
    ExportConfig,
    "pipelines.stages.export:run_export",
    section="export",
    flags=["split", "reward", "format", "out"],
    shared=("run", "config", "quiet"),
    doc="""Write one split's trajectory table as transitions for d3rlpy, numpy (.npz) or a spreadsheet (.csv).
    Observations, actions, rewards, terminals and timeouts; d3rlpy reads the file with ReplayBuffer.load.""",
)
