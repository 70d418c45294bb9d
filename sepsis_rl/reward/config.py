"""The settings of the learned reward models: the training loop they share, the preference model
(and its labels) and RRD. Apart from the models, so that the stages' config models and the CLI's
help import no torch."""

from __future__ import annotations

from typing import Literal

import pydantic

from sepsis_rl.config import StrictConfig
from sepsis_rl.reward.labels import check_thresholds


class RewardTrainingConfig(StrictConfig):
    """Optimisation settings common to every learned reward model (paper Table 5)."""

    steps: int = pydantic.Field(30_000, gt=0, description="gradient steps (Table 5: 30,000)")
    batch_size: int = pydantic.Field(
        32, gt=0, description="trajectories per gradient step (H of Algorithm 1)"
    )
    learning_rate: float = pydantic.Field(1e-3, gt=0, description="Adam learning rate (Table 5)")
    eval_every: int = pydantic.Field(500, gt=0, description="steps between validations")
    patience: int = pydantic.Field(10, gt=0, description="validations without improvement before stopping")
    seed: int = pydantic.Field(0, ge=0, description="seeds the initial weights, sampling and dropout")


REWARD_METHODS = ("preference", "rrd-biased", "rrd-unbiased")  # what fit-reward fits; relabel applies each
# selection_metric -> (its history column, whether higher is better)
SELECTION = {
    "log-loss": ("val_log_loss", False),
    "macro-f1": ("val_macro_f1", True),
    "weighted-loss": ("val_loss", False),
}


class PreferenceConfig(RewardTrainingConfig):
    """The preference model (Tables 2 and 5) and its labels."""

    eta1: float = pydantic.Field(0.3, description="z below eta1 is bad (eq. 7)")
    eta2: float = pydantic.Field(0.7, description="z above eta2 is good (eq. 7)")
    embed_dim: int = pydantic.Field(32, gt=0, description="token embedding size (Table 5: 32)")
    feedforward_dim: int = pydantic.Field(
        128, gt=0, description="transformer feed-forward size (Table 5: 128)"
    )
    n_heads: int = pydantic.Field(2, gt=0, description="attention heads (Table 5: 2)")
    n_layers: int = pydantic.Field(3, gt=0, description="transformer layers (Table 5: 3)")
    dropout: float = pydantic.Field(
        0.1, ge=0, lt=1, description="embedding and residual dropout (Table 5: 0.1)"
    )
    # Table 5 drops attention weights too; the authors' code does not (0.0 in every encoder layer).
    # On CPU a dropout on the weights also forces attention onto its unfused path: about 4x slower
    # on MiniGrid's 1,280-token trajectories (benchmarks/minigrid_speed.py).
    attention_dropout: float = pydantic.Field(
        0.1, ge=0, lt=1, description="dropout on the attention weights (Table 5: 0.1; the authors' code: 0)"
    )
    max_length: int = pydantic.Field(256, gt=0, description="longest trajectory (positional encoding size)")
    class_weights: Literal["inverse", "paper"] = pydantic.Field(
        "inverse", description="w(x) of eq. 9: 1/count normalised, or the printed softmax of 1/count"
    )
    # The minority label is favoured once: stays drawn with probability w(y), loss unweighted. In
    # expectation that is the class-balanced risk, as uniform draws with the loss weighted by w(y)
    # (eq. 10) are, but every term of a batch weighs 1, so the gradient is less noisy when w is
    # unequal (resampling beats reweighting under SGD: An, Ying and Zhu, ICLR 2021). The paper does
    # both, Algorithm 1's draws and eq. 10's weights: label k's share of the expected loss becomes
    # proportional to 1 / count_k, the class prior inverted (reports/reward_quality.md measures the
    # two); `loss_weights = "class"` keeps that.
    sampling: Literal["weighted", "uniform"] = pydantic.Field(
        "weighted", description="training trajectories drawn with probability w(y) (Algorithm 1) or uniformly"
    )
    loss_weights: Literal["none", "class"] = pydantic.Field(
        "none",
        description="each prefix's loss unweighted, or multiplied by w(y) (eq. 10); `class` with "
        "weighted sampling is the paper's Algorithm 1, the minority label favoured twice",
    )
    # The class-weighted val loss shares training's tilt to the minority, so it can keep a step
    # that predicts the minority label for every stay. The unweighted log-loss (each stay once)
    # and macro-F1 of the trajectory label cannot be won by a constant prediction: the majority
    # baseline is their best constant. `weighted-loss` is the earlier default selection.
    selection_metric: Literal["log-loss", "macro-f1", "weighted-loss"] = pydantic.Field(
        "log-loss",
        description="the val metric whose best step's weights are kept: the unweighted log-loss "
        "of the trajectory label (mean -log p_y over whole stays), its macro-F1, or "
        "eq. 10's class-weighted loss",
    )

    @pydantic.model_validator(mode="after")
    def _thresholds_and_heads(self) -> PreferenceConfig:
        check_thresholds(self.eta1, self.eta2)
        if self.embed_dim % self.n_heads:
            raise ValueError(f"embed_dim {self.embed_dim} must be a multiple of n_heads {self.n_heads}")
        return self


class RRDConfig(RewardTrainingConfig):
    """RRD's reward network and its step sampling."""

    hidden_dim: int = pydantic.Field(128, gt=0, description="width of the two hidden layers of r(s, a)")
    n_samples: int = pydantic.Field(64, gt=0, description="K: steps sampled per trajectory, min(K, T) used")
