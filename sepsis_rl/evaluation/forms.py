"""The form of a policy that is evaluated and deployed: its action distribution per state.

A trained policy is a Q-function (or a classifier); what treats patients is one of its forms:
- `greedy`: always argmax Q (one-hot on `greedy_action`), what `recommend` and the paper deploy;
- `softmax`: softmax(Q / temperature) (`Policy.action_probabilities`), the paper's pi_e in WDR;
- `mixture`: (1 - eps) greedy + eps pi_b, "stay close to the physicians": every action the
  physicians take keeps probability >= eps pi_b, so the importance ratio of a logged action is at
  least eps, where greedy's is 0 for every disagreement.
Off-policy estimates and the simulator's ground truth must score the same form; the closed loop
samples the actions of a stochastic form (`sepsis_rl.cohort.simulator.rollout`'s
`action_distribution`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Literal

import numpy as np

from sepsis_rl.actions import sample_actions
from sepsis_rl.policy.base import Policy, input_states

FormName = Literal["greedy", "softmax", "mixture"]
FORM_NAMES: tuple[str, ...] = ("greedy", "softmax", "mixture")


@dataclass(frozen=True)
class PolicyForm:
    """Which distribution of a policy is meant; `probabilities` gives it for a batch of states."""

    name: FormName = "greedy"
    temperature: float = 1.0  # softmax only
    mixture_eps: float = 0.1  # mixture only: the physicians' share

    def __post_init__(self) -> None:
        if self.name not in FORM_NAMES:
            raise ValueError(f"form: unknown policy form {self.name!r} (use {', '.join(FORM_NAMES)})")
        if not self.temperature > 0:
            raise ValueError(f"temperature: must be > 0, got {self.temperature}")
        if not 0 <= self.mixture_eps <= 1:
            raise ValueError(f"mixture_eps: must be in [0, 1], got {self.mixture_eps}")

    @property
    def needs_behaviour(self) -> bool:
        """Whether `probabilities` reads pi_b of the states."""
        return self.name == "mixture"

    @property
    def stochastic(self) -> bool:
        return self.name != "greedy"

    def describe(self) -> str:
        """`greedy`, `softmax (T = 5)`, `mixture (eps = 0.1)`: the name the report shows."""
        if self.name == "softmax":
            return f"softmax (T = {self.temperature:g})"
        if self.name == "mixture":
            return f"mixture (eps = {self.mixture_eps:g})"
        return "greedy"

    def probabilities(
        self, policy: Policy, states: np.ndarray, behaviour: np.ndarray | None = None
    ) -> np.ndarray:
        """[N, n_actions] float64: this form of `policy` at `states`; `behaviour` is pi_b(. | states)
        [N, n_actions], needed by `mixture` only."""
        if self.name == "softmax":
            return np.asarray(policy.action_probabilities(states, self.temperature), dtype=np.float64)
        greedy = np.eye(policy.n_actions)[np.asarray(policy.greedy_action(states), dtype=np.int64)]
        if self.name == "greedy":
            return greedy
        if behaviour is None or np.shape(behaviour) != greedy.shape:
            raise ValueError(f"behaviour: the mixture form needs pi_b of every state as {list(greedy.shape)}")
        return (1.0 - self.mixture_eps) * greedy + self.mixture_eps * np.asarray(behaviour, dtype=np.float64)

    def action_distribution(
        self, policy: Policy, behaviour: Callable[[np.ndarray], np.ndarray] | None = None
    ) -> FormDistribution | None:
        """This form of `policy` for the simulator to sample from (`FormDistribution`); None for
        greedy (the closed loop then treats with `greedy_action`). `behaviour` maps states to pi_b
        (given s_t of a policy's history input)."""
        if not self.stochastic:
            return None
        if self.needs_behaviour and behaviour is None:
            raise ValueError("behaviour: the mixture form needs a behaviour model of the simulator's states")
        return FormDistribution(self, policy, behaviour)


@dataclass(frozen=True)
class FormDistribution:
    """A stochastic form of one policy in the closed loop: called on policy inputs, its action
    probabilities [N, n_actions]; `sample(inputs, uniforms)`, one action per row from one uniform
    each. The mixture samples by composition: a uniform below eps picks the physicians' component
    and, rescaled to [0, 1), draws from pi_b; any other treats with the greedy action. That is an
    exact draw of (1 - eps) greedy + eps pi_b, and pi_b (a neighbour search per state for the KNN
    physician) is read only for the eps share of rows that take it. The softmax draws by inverse
    CDF of its probabilities."""

    form: PolicyForm
    policy: Policy
    behaviour: Callable[[np.ndarray], np.ndarray] | None = None

    def __call__(self, inputs: np.ndarray) -> np.ndarray:
        pi_b = self.behaviour(input_states(self.policy, inputs)) if self.form.needs_behaviour else None
        return self.form.probabilities(self.policy, inputs, pi_b)

    def sample(self, inputs: np.ndarray, uniforms: np.ndarray) -> np.ndarray:
        if self.form.name != "mixture":
            return sample_actions(self(inputs), uniforms)
        eps = self.form.mixture_eps
        actions = np.asarray(self.policy.greedy_action(inputs), dtype=np.int64).copy()
        physicians = np.flatnonzero(np.asarray(uniforms) < eps)
        if physicians.size:
            pi_b = self.behaviour(input_states(self.policy, inputs[physicians]))
            actions[physicians] = sample_actions(pi_b, np.asarray(uniforms)[physicians] / eps)
        return actions
