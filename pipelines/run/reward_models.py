"""The fitted reward models of a run folder: DIR/reward/<method>/model.pt, as fit-reward writes it
(the model's state_dict) and relabel reads it back."""

from __future__ import annotations

from pathlib import Path

import torch

from sepsis_rl.reward.preference import PreferenceRewardModel
from sepsis_rl.reward.rrd import RRDRewardModel


def load_reward_model(folder: Path, device: torch.device) -> PreferenceRewardModel | RRDRewardModel:
    """The model fitted in `folder` (DIR/reward/<method>/): the preference model or RRD, by the name."""
    state = torch.load(folder / "model.pt", map_location=device, weights_only=True)
    model_class = PreferenceRewardModel if folder.name == "preference" else RRDRewardModel
    return model_class.from_state_dict(state, device=device)
