"""Stage `simulate`: a policy's true outcome on the synthetic cohort.

`run_simulate` rolls a reference policy or a trained policy folder out in closed loop and returns
the JSON-ready summary (mortality with its 95% interval, mean discounted return).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pipelines.run.artifacts import RunFolder, record_stage
from pipelines.run.progress import progress_bar
from pipelines.stages.config import SimulateConfig
from sepsis_rl.cohort.simulator import REFERENCE_POLICIES, rollout
from sepsis_rl.errors import UserInputError


def run_simulate(config: SimulateConfig, run: RunFolder, quiet: bool = False) -> dict[str, Any]:
    policy, transform, inputs = _resolve_policy(config, run)
    with progress_bar(f"rollout {config.policy}", total=18, quiet=quiet) as progress:
        result = rollout(
            policy, config.patients, config.seed, transform=transform, gamma=config.gamma, progress=progress
        )
    record_stage(run, "simulate", config, config.seed, inputs=inputs, outputs=[])
    return {**result.to_dict(), "policy": config.policy, "seed": config.seed}


def _resolve_policy(config: SimulateConfig, run: RunFolder):
    """A reference name as it is, or a policy folder loaded with the run's fitted transform."""
    if config.policy in REFERENCE_POLICIES:
        return config.policy, None, []
    folder = Path(config.policy)
    if not folder.is_dir():
        raise UserInputError(
            f"--policy {config.policy}: neither a reference policy ({', '.join(REFERENCE_POLICIES)}) "
            "nor a policy folder"
        )
    from pipelines.run.provenance import require_policy_of_run
    from sepsis_rl.features.transform import CohortTransform
    from sepsis_rl.policy.registry import load_policy
    from sepsis_rl.runtime import resolve_device

    policy = load_policy(folder, device=str(resolve_device(config.device)))
    require_policy_of_run(folder, run)  # it reads the simulator's states through this run's transform
    transform_path = run.require(run.transform, "preprocess")
    try:
        payload = json.loads(transform_path.read_text())
    except json.JSONDecodeError as error:
        raise UserInputError(f"{transform_path}: not valid JSON ({error})") from None
    return policy, CohortTransform.from_dict(payload), [transform_path, folder / "weights.pt"]
