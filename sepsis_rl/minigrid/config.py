"""The settings of the online MiniGrid runs: the task, the methods, PPO and the reward models. Apart
from the loop, so that the `minigrid` command's config and help import no torch.

The paper gives no PPO settings, network or reward-model schedule for MiniGrid (appendix E.3).
PPO's values are rl-starter-files' (lcswillems/rl-starter-files, `train.py` defaults for its PPO
from torch-ac): 16 environments x 128 frames, Adam 1e-3, gamma 0.99, GAE lambda 0.95, entropy 0.01,
value coefficient 0.5, clip 0.2, 4 epochs, minibatch 256, gradient norm 0.5.
"""

from __future__ import annotations

from typing import Literal

import pydantic

from sepsis_rl.config import Discount, StrictConfig
from sepsis_rl.online.config import OnlineRewardModels, preference_field, rrd_field
from sepsis_rl.reward.config import PreferenceConfig, RRDConfig


class PPOConfig(StrictConfig):
    """rl-starter-files' PPO defaults (module docstring)."""

    n_envs: int = pydantic.Field(16, gt=0, description="environments stepped together (gymnasium vector API)")
    rollout_steps: int = pydantic.Field(128, gt=0, description="frames per environment per update")
    learning_rate: float = pydantic.Field(1e-3, gt=0, description="Adam learning rate")
    gamma: Discount = pydantic.Field(0.99, description="discount factor")
    gae_lambda: float = pydantic.Field(0.95, ge=0, le=1, description="lambda of GAE")
    entropy_coef: float = pydantic.Field(0.01, ge=0, description="weight of the entropy bonus")
    value_coef: float = pydantic.Field(0.5, ge=0, description="weight of the value loss")
    clip: float = pydantic.Field(0.2, gt=0, description="epsilon of the clipped objective (policy and value)")
    epochs: int = pydantic.Field(4, gt=0, description="passes over each rollout")
    batch_size: int = pydantic.Field(256, gt=0, description="frames per gradient step")
    max_grad_norm: float = pydantic.Field(0.5, gt=0, description="gradient norm clip")
    hidden: int = pydantic.Field(64, gt=0, description="width of the observation embedding and the heads")


Method = Literal["preference", "ppo", "ircr", "rrd-biased", "rrd-unbiased"]

METHODS: tuple[str, ...] = Method.__args__

Task = Literal["redbluedoors", "doorkey", "crossing", "doorkey-5x5"]

# eq. 7's thresholds as on PointMaze; trajectories up to the longest step limit (640). Few and short
# reward-model steps: a 640-step trajectory is 1,280 tokens, which makes the reward model most of the
# preference method's time on CPU (benchmarks/minigrid_speed.py measures its share). No dropout on
# the attention weights, as in the authors' encoder layers: over 1,280 tokens it costs about 4x.
ONLINE_PREFERENCE = {"eta1": 0.55, "eta2": 0.8, "batch_size": 8, "max_length": 640, "attention_dropout": 0.0}


class MiniGridOnlineConfig(OnlineRewardModels):
    """One online run on a MiniGrid task (everything but the method and the seed)."""

    online_preference = ONLINE_PREFERENCE

    env: Task = pydantic.Field(
        "doorkey", description="MiniGrid task; Table 8 runs the first three, doorkey-5x5 is a quick one"
    )
    steps: int = pydantic.Field(1_000_000, gt=0, description="environment steps (the paper trains 1.5M-10M)")
    eval_every: int = pydantic.Field(
        50_000, gt=0, description="environment steps between evaluations (at the next PPO update)"
    )
    eval_episodes: int = pydantic.Field(
        10, gt=0, description="episodes of the stochastic policy per evaluation"
    )
    # per env frames rather than per PPO update, so that the reward model's training per frame is
    # the same whatever the number of environments (2,048 frames: one update of the default 16 x 128)
    reward_update_every: int = pydantic.Field(
        2048, gt=0, description="env frames between reward-model trainings (at the next PPO update)"
    )
    reward_update_steps: int = pydantic.Field(
        2, gt=0, description="reward-model gradient steps per training, before the rollout's GAE"
    )
    reward_initial_steps: int = pydantic.Field(
        10, gt=0, description="reward-model gradient steps of the first update (the first finished episodes)"
    )
    store_size: int = pydantic.Field(
        50_000, gt=0, description="transitions of whole episodes kept as the reward models' trajectory space"
    )
    device: str = pydantic.Field("auto", description="auto, cpu, cuda or cuda:N (PPO and reward models)")
    ppo: PPOConfig = pydantic.Field(default_factory=PPOConfig, description="PPO (rl-starter-files' values)")
    preference: PreferenceConfig = preference_field(ONLINE_PREFERENCE)
    rrd: RRDConfig = rrd_field()
