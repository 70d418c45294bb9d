"""`sepsis-rl relabel`."""

from cli.options import stage_command
from pipelines.stages.config import RelabelConfig
from pipelines.stages.relabel import run_relabel

relabel = stage_command(
    RelabelConfig,
    run_relabel,
    section="relabel",
    flags=[],
    doc="""Write DIR/data/relabelled/{train,val,test}.parquet: every step's reward from each fitted
    model (eq. 11 for the preference model, also divided by the stay's length T, RRD), IRCR and
    R_ep / T, plus the preference labels.
    R_ep, its noise and seed are those the models were fitted with.""",
)
