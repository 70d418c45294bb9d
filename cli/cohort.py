"""`sepsis-rl cohort`."""

from cli.options import stage_command
from pipelines.stages.config import CohortConfig

cohort = stage_command(
    CohortConfig,
    "pipelines.stages.cohort:run_cohort",
    section="cohort",
    flags=["patients", "out", "format"],
    doc="""Write a synthetic MIMIC-style cohort (hourly or MIMICtable) from the ground-truth simulator.

    The physician treats every stay; same seed, byte-identical file. The run manifest records it.
    """,
)
