"""`sepsis-rl train-policy`."""

from typing import Any

from cli.options import Flag, stage_command
from pipelines.stages.config import TrainPolicyConfig
from sepsis_rl.errors import ParameterError, UserInputError


def _one_seed_option(values: dict[str, Any], config_file: Any) -> dict[str, Any]:
    """`--seed N` is short for `--seeds N`."""
    seed = values.pop("seed", None)
    if seed is not None and values.get("seeds") is not None:
        raise UserInputError("--seed and --seeds: give one of them")
    if seed is not None and seed < 0:  # checked here: as one of --seeds it would be blamed on --seeds
        raise ParameterError("seed", f"{seed}: a seed is a whole number >= 0")
    if seed is not None:
        values["seeds"] = [seed]
    return values


train_policy = stage_command(
    TrainPolicyConfig,
    "pipelines.stages.train_policy:run_train_policy",
    section="train_policy",
    flags=[
        "algo",
        "reward",
        "steps",
        Flag("seeds", parse=str),
        "resume",
        "data",
        "compile",
        "select",
        "keep_checkpoints",
        "name",
    ],
    shared=("run", "seed", "device", "config", "quiet"),
    adjust=_one_seed_option,
    doc="""Learn a treatment policy offline (d3qn-ec, the paper's learner, and baselines).

    Writes DIR/policies/<algo>-<reward>-s<seed>/ (weights.pt, config.json, training.json, curve.csv, curve.png).
    """,
)
