"""ICU-Sepsis (Choudhary et al. 2024, the `icu-sepsis` package) as a source of logged stays with a
known MDP behind them.

The package's MDP (`icu_sepsis.ICUSepsisEnv`, its public `dynamics`, `expert_policy`,
`state_cluster_centers` and `sofa_scores`): 716 states, the first 713 clusters of MIMIC-III sepsis
stays' 4-hour steps, then death (713), survival (714) and an absorbing state after both (715);
the same 25 actions as ours (5 * iv_bin + vaso_bin, quartiles of the non-zero doses); P[s, a, s'],
the initial-state distribution d_0, and the physicians' (expert) policy, the stays' action shares
of each state. Each state is observed as its cluster centre in AI-Clinician's 47 normalised
features (`FEATURES`, the order the package was built with), plus optional Gaussian noise in those
units, so learners face a continuous state. The true state stays in the table's `mdp_state`
column, which no learner reads (they read `s_*`), so ground truth can map stays to MDP states.

Where we follow the package: its transition tensor as `env.step` uses it (an inadmissible action
moves as the mean of the admissible ones, its v2 default), its d_0 and expert policy, undiscounted
survival as its value. Where we do not: a stay is logged until the MDP reaches death or survival
(no 500-step cap: the longest of 20,000 stays is about 100 steps); the terminal reward is ours
(+-15 at the last step); `reward_hand` (eq. 15) reads each state's mean SOFA from the package
and has no lactate term, since the centres give lactate only as a z-score of unknown scale.
"""

from __future__ import annotations

import contextlib
import io
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType

import numpy as np
import pandas as pd

from sepsis_rl.actions import N_ACTIONS, N_BINS, bins_of
from sepsis_rl.cohort.simulator import wilson_interval
from sepsis_rl.data.schema import (
    ACTION_COLUMN,
    DIED_COLUMN,
    DONE_COLUMN,
    STAY_COLUMN,
    STEP_COLUMN,
    state_column,
)
from sepsis_rl.errors import ParameterError, UserInputError
from sepsis_rl.evaluation.mdp import optimal_policy, policy_value
from sepsis_rl.features.rewards import HandRewardConfig, hand_reward, last_step_mask, terminal_reward

# AI-Clinician's state features as the package's build orders them: binary, z-scored, log z-scored
FEATURES = (
    *("gender", "mechvent", "max_dose_vaso", "re_admission"),
    *("age", "Weight_kg", "GCS", "HR", "SysBP", "MeanBP", "DiaBP", "RR", "Temp_C", "FiO2_1"),
    *("Potassium", "Sodium", "Chloride", "Glucose", "Magnesium", "Calcium", "Hb", "WBC_count"),
    *("Platelets_count", "PTT", "PT", "Arterial_pH", "paO2", "paCO2", "Arterial_BE", "HCO3"),
    *("Arterial_lactate", "SOFA", "SIRS", "Shock_Index", "PaO2_FiO2", "cumulated_balance"),
    *("SpO2", "BUN", "Creatinine", "SGOT", "SGPT", "Total_bili", "INR", "input_total"),
    *("input_4hourly", "output_total", "output_4hourly"),
)
MDP_STATE_COLUMN = "mdp_state"  # the true state of each step (not an `s_` column: no learner sees it)
DEATH, SURVIVAL = 713, 714
N_LIVING = 713  # states 0..712 are patients in the ICU
OBSERVATION_DRAWS = 32  # noisy observations of each state a policy's per-state distribution averages


@dataclass(frozen=True)
class IcuSepsisMDP:
    """The package's MDP as arrays (states 0..715, actions 0..24)."""

    transitions: np.ndarray  # [S, A, S] P(s' | s, a)
    initial: np.ndarray  # [S] d_0
    physician: np.ndarray  # [S, A] the physicians' policy (a uniform row on the terminal states)
    centres: np.ndarray  # [S, 47] each state's cluster centre in FEATURES
    sofa: np.ndarray  # [S] each state's mean SOFA score (0 on the terminal states)

    @property
    def n_states(self) -> int:
        return len(self.initial)

    @property
    def terminal(self) -> np.ndarray:
        """[S] true on death, survival and the absorbing state after them."""
        return np.arange(self.n_states) >= N_LIVING

    def state_columns(self) -> list[str]:
        return [state_column(feature) for feature in FEATURES]

    def observe(self, states: np.ndarray, noise: float, rng: np.random.Generator) -> np.ndarray:
        """float32 [N, 47]: each state's centre plus N(0, noise^2) in every feature."""
        centres = self.centres[np.asarray(states)]
        if noise > 0:
            centres = centres + noise * rng.standard_normal(centres.shape)
        return centres.astype(np.float32)

    def outcome_rewards(self, terminal: float) -> np.ndarray:
        """[S, S'] the terminal reward of each transition: +terminal into survival, -terminal into death."""
        rewards = np.zeros((self.n_states, self.n_states))
        rewards[:, SURVIVAL], rewards[:, DEATH] = terminal, -terminal
        return rewards

    def hand_rewards(self, config: HandRewardConfig) -> np.ndarray:
        """[S, S'] reward_hand of each transition: eq. 15 on the states' mean SOFA (no lactate term)
        between living states, the terminal reward into death or survival."""
        sofa, sofa_next = self.sofa[:, None], self.sofa[None, :]
        shaping = config.c0 * ((sofa_next == sofa) & (sofa_next > 0)) + config.c1 * (sofa_next - sofa)
        shaping[:, N_LIVING:] = 0.0
        return shaping + self.outcome_rewards(config.terminal)

    def expected_rewards(self, transition_rewards: np.ndarray) -> np.ndarray:
        """[S, A] r(s, a) = sum_s' P(s' | s, a) R(s, s')."""
        return np.einsum("sat,st->sa", self.transitions, transition_rewards)

    def survival_rewards(self) -> np.ndarray:
        """[S, A] P(survival next | s, a): its undiscounted value is the probability of surviving."""
        return self.transitions[:, :, SURVIVAL]


def import_icu_sepsis() -> ModuleType:
    """The `icu_sepsis` package (imported, it registers its gymnasium environments); a one-line
    error naming the extra when it is not installed."""
    try:
        # the package imports the old `gym` too, which prints an unmaintained-notice on import
        with contextlib.redirect_stderr(io.StringIO()), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import icu_sepsis
    except ImportError:
        raise UserInputError(
            "--source icu-sepsis needs the icu-sepsis package: pip install 'sepsis-rl[icu-sepsis]'"
        ) from None
    return icu_sepsis


def load_icu_sepsis() -> IcuSepsisMDP:
    """The package's MDP; a one-line error naming the extra when the package is not installed."""
    env = import_icu_sepsis().ICUSepsisEnv()
    dynamics = env.dynamics
    physician = np.array(env.expert_policy, dtype=np.float64)
    physician[N_LIVING:] = 1.0 / N_ACTIONS  # never used: no action is taken there
    return IcuSepsisMDP(
        transitions=np.asarray(dynamics["tx_mat"], dtype=np.float64),
        initial=np.asarray(dynamics["d_0"], dtype=np.float64),
        physician=physician,
        centres=np.asarray(env.state_cluster_centers, dtype=np.float64),
        sofa=np.asarray(env.sofa_scores, dtype=np.float64),
    )


def _draw(probabilities: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One index per row of [N, K] probabilities (inverse CDF)."""
    cumulative = np.cumsum(probabilities, axis=1)
    draws = rng.random(len(probabilities)) * cumulative[:, -1]
    return np.minimum((cumulative <= draws[:, None]).sum(axis=1), probabilities.shape[1] - 1)


def log_stays(mdp: IcuSepsisMDP, n_patients: int, seed: int) -> pd.DataFrame:
    """`n_patients` stays of the physicians' policy from d_0 until death or survival: one row per
    step (icustayid 1..n, step, mdp_state, action, died)."""
    if n_patients < 1:
        raise ParameterError("n_patients", f"must be >= 1, got {n_patients}")
    rng = np.random.default_rng(seed)
    state = _draw(np.broadcast_to(mdp.initial, (n_patients, mdp.n_states)), rng)
    stay = np.arange(1, n_patients + 1)
    rows: list[tuple[np.ndarray, ...]] = []
    step = 0
    while len(stay):
        action = _draw(mdp.physician[state], rng)
        next_state = _draw(mdp.transitions[state, action], rng)
        rows.append((stay, np.full(len(stay), step), state, action, next_state))
        living = next_state < N_LIVING
        stay, state, step = stay[living], next_state[living], step + 1
    stays, steps, states, actions, next_states = (np.concatenate(column) for column in zip(*rows))
    order = np.lexsort((steps, stays))
    frame = pd.DataFrame(
        {
            STAY_COLUMN: stays[order],
            STEP_COLUMN: steps[order],
            MDP_STATE_COLUMN: states[order],
            ACTION_COLUMN: actions[order],
        }
    )
    final = next_states[order][last_step_mask(frame[STAY_COLUMN].to_numpy())]
    frame[DIED_COLUMN] = np.repeat((final == DEATH).astype(np.int64), frame.groupby(STAY_COLUMN).size())
    return frame


def trajectory_table(
    mdp: IcuSepsisMDP, stays: pd.DataFrame, noise: float, seed: int, hand: HandRewardConfig
) -> pd.DataFrame:
    """The trajectory table of `log_stays`' rows: the observed states (`s_*`), the action's bins,
    done, reward_terminal, reward_hand, died, sofa and the true `mdp_state`."""
    if not noise >= 0:
        raise ParameterError("observation_noise", f"must be >= 0, got {noise}")
    stay_ids = stays[STAY_COLUMN].to_numpy(np.int64)
    states = stays[MDP_STATE_COLUMN].to_numpy(np.int64)
    died = stays[DIED_COLUMN].to_numpy(np.int64)
    done = last_step_mask(stay_ids)
    iv_bin, vaso_bin = bins_of(stays[ACTION_COLUMN].to_numpy(np.int64))
    observed = mdp.observe(states, noise, np.random.default_rng(seed))
    sofa = mdp.sofa[states]
    table = {STAY_COLUMN: stay_ids, STEP_COLUMN: stays[STEP_COLUMN].to_numpy(np.int64)}
    table.update(zip(mdp.state_columns(), observed.T))
    table.update(
        {
            ACTION_COLUMN: stays[ACTION_COLUMN].to_numpy(np.int64),
            "iv_bin": iv_bin,
            "vaso_bin": vaso_bin,
            DONE_COLUMN: done,
            "reward_terminal": terminal_reward(done, died, hand.terminal),
            "reward_hand": hand_reward(stay_ids, sofa, np.zeros(len(sofa)), died, hand),
            DIED_COLUMN: died,
            "sofa": sofa,
            MDP_STATE_COLUMN: states,
        }
    )
    return pd.DataFrame(table)


def state_policy(
    mdp: IcuSepsisMDP,
    probabilities: Callable[[np.ndarray], np.ndarray],
    noise: float,
    draws: int,
    seed: int,
) -> np.ndarray:
    """[S, A] the per-state action distribution of a policy that acts on observations:
    `probabilities` (observations [N, 47] -> [N, A]) averaged over `draws` noisy observations of
    each living state (one draw, the centre itself, without noise); uniform on the terminal states."""
    rng = np.random.default_rng(seed)
    n_draws = draws if noise > 0 else 1
    living = np.repeat(np.arange(N_LIVING), n_draws)
    shares = np.asarray(probabilities(mdp.observe(living, noise, rng)), dtype=np.float64)
    policy = np.full((mdp.n_states, N_ACTIONS), 1.0 / N_ACTIONS)
    policy[:N_LIVING] = shares.reshape(N_LIVING, n_draws, N_ACTIONS).mean(axis=1)
    return policy


@dataclass(frozen=True)
class TrueOutcome:
    """A policy's outcome on the MDP from d_0: exact (`true_outcome`), or sampled on `n_patients`
    stays (`sampled_outcome`, with its 95% Wilson interval)."""

    survival: float  # probability of reaching survival
    mean_return: float  # expected discounted return of the evaluation reward
    n_patients: int | None = None  # None: exact
    sampled_ci: tuple[float, float] | None = None  # of the mortality, where sampled
    return_se: float = 0.0  # standard error of mean_return (0 where exact)

    @property
    def mortality(self) -> float:
        return 1.0 - self.survival

    @property
    def mortality_ci(self) -> tuple[float, float]:
        """The 95% interval of the mortality: the point itself where exact."""
        return self.sampled_ci if self.sampled_ci is not None else (self.mortality, self.mortality)


def true_outcome(
    mdp: IcuSepsisMDP, policy: np.ndarray, transition_rewards: np.ndarray, gamma: float
) -> TrueOutcome:
    """The exact survival (undiscounted) and discounted return of `policy` [S, A] from d_0;
    `transition_rewards` [S, S'] is the evaluation reward (`outcome_rewards`, `hand_rewards`)."""
    survival = policy_value(mdp.transitions, mdp.survival_rewards(), policy, mdp.terminal, 1.0)
    value = policy_value(
        mdp.transitions, mdp.expected_rewards(transition_rewards), policy, mdp.terminal, gamma
    )
    return TrueOutcome(float(mdp.initial @ survival), float(mdp.initial @ value))


def reference_policies(
    mdp: IcuSepsisMDP, transition_rewards: np.ndarray, gamma: float
) -> dict[str, np.ndarray]:
    """[S, A] policies to read the others against: the physicians', uniformly random, and the
    optimal one for the evaluation reward (value iteration, told the true states)."""
    _, best = optimal_policy(mdp.transitions, mdp.expected_rewards(transition_rewards), mdp.terminal, gamma)
    return {
        "physician": mdp.physician,
        "random": np.full((mdp.n_states, N_ACTIONS), 1.0 / N_ACTIONS),
        "optimal": np.eye(N_ACTIONS)[best],
    }


def sampled_outcome(
    mdp: IcuSepsisMDP,
    probabilities: Callable[[np.ndarray], np.ndarray],
    history_steps: int,
    n_patients: int,
    seed: int,
    noise: float,
    transition_rewards: np.ndarray,
    gamma: float,
) -> TrueOutcome:
    """The outcome of a policy whose action depends on the stay's earlier steps (`history_steps`
    k > 0, so it has no distribution per MDP state for `true_outcome`), sampled: `n_patients` stays
    from d_0, each step's state observed as in `state_policy` (its centre plus noise), the policy's
    input the history input of `sepsis_rl.data.views.history_states` (the k observations before
    with the action given at each, zeros before admission), its action drawn from
    `probabilities` (inputs -> [N, A]), until death or survival."""
    if n_patients < 1:
        raise ParameterError("n_patients", f"must be >= 1, got {n_patients}")
    rng = np.random.default_rng(seed)
    state = _draw(np.broadcast_to(mdp.initial, (n_patients, mdp.n_states)), rng)
    alive = np.arange(n_patients)
    past = np.zeros((n_patients, history_steps, mdp.centres.shape[1] + 2), dtype=np.float32)
    returns, discount = np.zeros(n_patients), np.ones(n_patients)
    survived = np.zeros(n_patients, dtype=bool)
    while len(alive):
        observed = mdp.observe(state, noise, rng)
        inputs = np.concatenate([past[alive].reshape(len(alive), -1), observed], axis=1)
        action = _draw(np.asarray(probabilities(inputs), dtype=np.float64), rng)
        next_state = _draw(mdp.transitions[state, action], rng)
        returns[alive] += discount[alive] * transition_rewards[state, next_state]
        discount[alive] *= gamma
        doses = np.stack(bins_of(action), axis=1) / (N_BINS - 1)
        past[alive] = np.concatenate([past[alive][:, 1:], np.concatenate([observed, doses], 1)[:, None]], 1)
        survived[alive] = next_state == SURVIVAL
        living = next_state < N_LIVING
        alive, state = alive[living], next_state[living]
    deaths = int(n_patients - survived.sum())
    return TrueOutcome(
        survival=float(survived.mean()),
        mean_return=float(returns.mean()),
        n_patients=n_patients,
        sampled_ci=wilson_interval(deaths, n_patients),
        return_se=float(returns.std(ddof=1) / np.sqrt(n_patients)) if n_patients > 1 else float("inf"),
    )


def policy_outcome(
    mdp: IcuSepsisMDP,
    probabilities: Callable[[np.ndarray], np.ndarray],
    history_steps: int,
    noise: float,
    patients: int,
    seed: int,
    transition_rewards: np.ndarray,
    gamma: float,
) -> TrueOutcome:
    """The outcome of a policy acting on observations (`probabilities`: its inputs -> [N, A]): exact,
    by `true_outcome` of its per-state distribution (`state_policy`, OBSERVATION_DRAWS noisy
    observations of each state); or, for a policy with history (no per-state distribution),
    `sampled_outcome` on `patients` stays."""
    if not history_steps:
        per_state = state_policy(mdp, probabilities, noise, OBSERVATION_DRAWS, seed)
        return true_outcome(mdp, per_state, transition_rewards, gamma)
    return sampled_outcome(
        mdp, probabilities, history_steps, patients, seed, noise, transition_rewards, gamma
    )
