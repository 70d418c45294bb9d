"""`sepsis-rl preprocess`."""

from cli.options import stage_command
from pipelines.stages.config import PreprocessConfig
from pipelines.stages.preprocess import run_preprocess

preprocess = stage_command(
    PreprocessConfig,
    run_preprocess,
    section="preprocess",
    flags=["input", "format", "columns", "outcome", "patients"],
    doc="""Turn a MIMIC-style cohort (hourly or MIMICtable) into 4-hour trajectories, rewards and splits.

    Writes DIR/data/{train,val,test}.parquet, transform.json and report.json. Runs on the CPU.
    """,
)
