"""`sepsis-rl relabel`."""

from cli.options import stage_command
from pipelines.stages.config import RelabelConfig

relabel = stage_command(
    RelabelConfig,
    "pipelines.stages.relabel:run_relabel",
    section="relabel",
    flags=[],
    doc="""Give every step of the run's splits the reward of each fitted model, IRCR and R_ep / T.
    Writes DIR/data/relabelled/{train,val,test}.parquet: the rewards (eq. 11 for the preference
    model, also divided by the stay's length T, RRD), plus the preference labels.
    R_ep, its noise and seed are those the models were fitted with.""",
)
