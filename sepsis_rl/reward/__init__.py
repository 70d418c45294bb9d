"""The reward core shared by sepsis and maze: preference labels (eqs. 6-7), the causal preference
transformer (eqs. 8-10), relabelling (eq. 11), IRCR, RRD and reward noise."""

from sepsis_rl.reward.batch import TrajectoryBatch
from sepsis_rl.reward.ircr import ircr_rewards, uniform_rewards
from sepsis_rl.reward.labels import BAD, GOOD, LABEL_NAMES, NEUTRAL, class_weights, preference_labels
from sepsis_rl.reward.noise import noisy_episodic_return, rescale_returns
from sepsis_rl.reward.preference import PreferenceConfig, PreferenceRewardModel
from sepsis_rl.reward.rrd import RRDConfig, RRDRewardModel

__all__ = [
    "BAD",
    "GOOD",
    "LABEL_NAMES",
    "NEUTRAL",
    "PreferenceConfig",
    "PreferenceRewardModel",
    "RRDConfig",
    "RRDRewardModel",
    "TrajectoryBatch",
    "class_weights",
    "ircr_rewards",
    "noisy_episodic_return",
    "preference_labels",
    "rescale_returns",
    "uniform_rewards",
]
