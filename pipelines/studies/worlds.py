"""Where a study's truth comes from: the world its run's stays were logged in.

- `SimulatorWorld`: our simulator. A policy's truth is a closed-loop rollout of its greedy form on
  new simulated patients (the same ones for every policy: common random numbers), with a 95% Wilson
  interval; references: the simulated physicians, `ObservationRule`, no treatment and the oracle.
- `IcuSepsisWorld`: ICU-Sepsis's MDP (a run from `preprocess --source icu-sepsis`). A policy's
  truth is exact, by dynamic programming on its per-state action distribution (evaluate's
  `IcuSepsisTruth`, the same functions), so its interval is the point and its `patients` None; a
  policy with history has no such distribution and is sampled on new stays of the MDP
  (`sampled_outcome`, a Wilson interval). References: the MDP's physicians, uniformly random, and
  the optimal policy (told the true states).

Both give, per policy, {"mortality", "mortality_ci", "mean_return", "return_ci", "patients"}: `patients` is how
many patients the truth was sampled on (the binomial part of a verdict's interval), None where it
is exact.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Callable
from typing import Any

import numpy as np

from pipelines.run.artifacts import RunFolder
from sepsis_rl.cohort.icu_sepsis import (
    TrueOutcome,
    load_icu_sepsis,
    policy_outcome,
    reference_policies,
    true_outcome,
)
from sepsis_rl.cohort.simulator import Z_95, rollout
from sepsis_rl.evaluation.estimators import GAMMA
from sepsis_rl.evaluation.forms import FormDistribution, PolicyForm
from sepsis_rl.features.transform import CohortTransform
from sepsis_rl.policy.base import Policy, history_steps
from sepsis_rl.policy.reference import ObservationRule


class SimulatorWorld:
    """Truth by closed-loop rollout on the simulator (its run's fitted transform reads the patients)."""

    title = "the simulator"
    references = ("physician", "observation rule", "no-treatment", "oracle")

    def __init__(self, transform: CohortTransform, patients: int, seed: int) -> None:
        self.transform, self.patients, self.seed = transform, patients, seed

    def truth(self, policy: Policy | str, patients: int | None = None) -> dict[str, Any]:
        """The greedy policy's (or a named reference's) truth."""
        return self._rollout(policy, patients or self.patients)

    def form_truth(
        self, policy: Policy, form: PolicyForm, behaviour: Callable[[np.ndarray], np.ndarray]
    ) -> dict[str, Any]:
        """`form` of the policy (the mixture's pi_b `behaviour`, states -> [N, A])."""
        return self._rollout(policy, self.patients, form.action_distribution(policy, behaviour))

    def _rollout(self, policy, patients: int, distribution=None) -> dict[str, Any]:
        result = rollout(policy, patients, self.seed, self.transform, GAMMA, action_distribution=distribution)
        return result.to_dict() | {"patients": patients}

    def reference_truths(self) -> dict[str, dict[str, Any]]:
        policies = {
            "physician": "physician",
            "observation rule": ObservationRule(self.transform),
            "no-treatment": "no-treatment",
            "oracle": "oracle",
        }
        return {name: self.truth(policy) for name, policy in policies.items()}

    def describe(self) -> str:
        return f"rolled out greedily on the same {self.patients:,} new patients (seed {self.seed})"


class IcuSepsisWorld:
    """Truth on ICU-Sepsis's MDP: exact by dynamic programming, sampled for a policy with history."""

    title = "ICU-Sepsis"
    references = ("physician", "random", "optimal")

    def __init__(self, observation_noise: float, terminal_reward: float, patients: int, seed: int) -> None:
        self.noise, self.terminal_reward, self.patients, self.seed = (
            observation_noise,
            terminal_reward,
            patients,
            seed,
        )

    @functools.cached_property
    def mdp(self):
        """The package's MDP, loaded when a truth is first asked for (a report alone needs none)."""
        return load_icu_sepsis()

    @property
    def rewards(self) -> np.ndarray:
        return self.mdp.outcome_rewards(self.terminal_reward)

    def truth(self, policy: Policy, patients: int | None = None) -> dict[str, Any]:
        """The greedy policy's truth (`patients`: where it is sampled; default the world's)."""
        return self._outcome(FormDistribution(PolicyForm("greedy"), policy), history_steps(policy), patients)

    def form_truth(
        self, policy: Policy, form: PolicyForm, behaviour: Callable[[np.ndarray], np.ndarray]
    ) -> dict[str, Any]:
        """`form` of the policy (the mixture's pi_b `behaviour`, states -> [N, A])."""
        return self._outcome(FormDistribution(form, policy, behaviour), history_steps(policy))

    def _outcome(self, probabilities, steps: int, patients: int | None = None) -> dict[str, Any]:
        n = patients or self.patients
        outcome = policy_outcome(
            self.mdp, probabilities, steps, self.noise, n, self.seed, self.rewards, GAMMA
        )
        return _described(outcome)

    def reference_truths(self) -> dict[str, dict[str, Any]]:
        policies = reference_policies(self.mdp, self.rewards, GAMMA)
        return {
            name: _described(true_outcome(self.mdp, policies[name], self.rewards, GAMMA))
            for name in self.references
        }

    def describe(self) -> str:
        return (
            "scored greedily on ICU-Sepsis's MDP, exactly by dynamic programming (a policy acting on "
            f"observations made a per-state distribution{self._noise_note()}; a policy with history, "
            f"which has none, run on {self.patients:,} stays sampled from the MDP, seed {self.seed})"
        )

    def _noise_note(self) -> str:
        if not self.noise:
            return ", each state observed as its cluster centre"
        return f", averaged over noisy observations of each state (SD {self.noise})"


def _described(outcome: TrueOutcome) -> dict[str, Any]:
    """An outcome as the studies store a truth (the keys of a rollout's `to_dict`)."""
    half = Z_95 * outcome.return_se
    return {
        "mortality": outcome.mortality,
        "mortality_ci": list(outcome.mortality_ci),
        "mean_return": outcome.mean_return,
        "return_ci": [outcome.mean_return - half, outcome.mean_return + half],
        "patients": outcome.n_patients,
    }


def world_of(run: RunFolder, patients: int, seed: int) -> SimulatorWorld | IcuSepsisWorld:
    """The world the run's preprocess logged its stays in (its manifest says)."""
    manifest = json.loads(run.manifest.read_text())
    preprocess = [entry["config"] for entry in manifest["stages"] if entry["stage"] == "preprocess"][-1]
    if preprocess.get("source") == "icu-sepsis":
        terminal = float(preprocess["hand_reward"]["terminal"])
        return IcuSepsisWorld(float(preprocess["observation_noise"]), terminal, patients, seed)
    return SimulatorWorld(CohortTransform.from_dict(json.loads(run.transform.read_text())), patients, seed)
