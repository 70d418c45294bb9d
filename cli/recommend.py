"""`sepsis-rl recommend`."""

from cli.options import stage_command
from pipelines.stages.config import RecommendConfig

recommend = stage_command(
    RecommendConfig,
    "pipelines.stages.recommend:run_recommend",
    section="recommend",
    flags=["policy", "input", "format", "columns", "out"],
    doc="""Recommend doses for new patients with a trained policy and the run's fitted transform.

    Writes per stay and 4-hour step the recommended action, its IV-fluid and vasopressor doses and the physician's.
    """,
)
