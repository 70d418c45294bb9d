"""The synthetic MIMIC-style cohort and its ground truth: one closed loop for every treating policy.

A stay is simulated hour by hour (physiology.py) for at most 72 hours and is cut short by death or
discharge. Every 4 hours the treating policy decides the doses of the next window from what it
knows; `generate_cohort` is that loop run with the physician and logged in the `hourly` format,
`rollout` is the same loop run with any other policy and scored on the hidden outcome.

Timing convention (the AI Clinician table's, and the trajectory table's):
- window t covers hours 4t .. 4t+3; the logged step t has state = mean of the observations of
  window t and action = the doses given in window t (fluid summed, vasopressor maximum);
- the observation of hour h is taken at the start of the hour, before that hour's fluid acts,
  with the vasopressor infusion that is running (the previous hour's rate);
- the doses of window t are decided at the start of window t from the observations of the
  completed windows 0 .. t-1 (a learned policy sees the state of step t-1);
- step 0: nothing is complete yet, so the doses of window 0 are decided from the admission hour
  alone (hour 0, taken before any treatment; a learned policy sees step 0 built from that hour).
So a learned policy acts one window after the state it reads, as a physician acting on charted
values does.

Missingness: vitals hourly (3% missing), temperature and GCS every 2-6 h, FiO2 hourly on the
ventilator, blood gases every 4-12 h, chemistry, blood count, coagulation and liver panels every
4-24 h; derived columns as the extraction computes them (Shock_Index = HR / SysBP, PaO2_FiO2 =
paO2 / the last FiO2, output_total and cumulated_balance summed since admission).

Outcome: `died_in_hosp` is death in the ICU window (P14) or, for stays that leave it alive, a draw
from the final hidden state (P15); `mortality_90d` adds later deaths. Neither is visible in the
observations. Common random numbers: the patients and the process noise depend on the seed only,
so two policies rolled out with one seed treat the same patients under the same luck.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Callable

import numpy as np
import pandas as pd

from sepsis_rl.actions import N_ACTIONS, bins_of, sample_actions
from sepsis_rl.cohort import physiology
from sepsis_rl.cohort.physician import (
    DEFAULT_IV_BIN_MEDIAN,
    DEFAULT_VASO_BIN_MEDIAN,
    NoTreatment,
    Oracle,
    Physician,
    RandomTreatment,
    WindowView,
)
from sepsis_rl.cohort.physiology import HourNoise
from sepsis_rl.cohort.schema import HOURLY_COLUMNS, HOURLY_DOSE_COLUMNS
from sepsis_rl.config import check_discount
from sepsis_rl.data.schema import (
    FEATURE_COLUMNS,
    HOURS_PER_STEP,
    MAX_HOURS,
    MAX_STEPS,
    STAY_COLUMN,
    STEP_COLUMN,
    TERMINAL_REWARD,
    TIME_COLUMN,
)
from sepsis_rl.data.views import history_states
from sepsis_rl.errors import ParameterError, UserInputError
from sepsis_rl.features.aggregation import aggregate_to_steps, charted_steps
from sepsis_rl.policy.base import Policy, history_steps

REFERENCE_POLICIES = ("physician", "no-treatment", "random", "oracle")
FEATURE_LIST = list(FEATURE_COLUMNS)


class Stream(IntEnum):
    """The simulator's independent random streams, one per purpose, so that changing how one is
    used leaves the others' draws (and every other number) as they were. The values are part of
    the seed: never renumber them."""

    PATIENTS = 0  # who is admitted: baseline traits and initial state
    HOURLY_DYNAMICS = 1  # per hour: physiology noise and the leave / die draws (common random numbers)
    MEASUREMENT = 2  # per hour: measurement noise of the charted values
    CHART_SCHEDULE = 3  # when each lab panel is drawn
    TREATING_POLICY = 4  # the physician's and the random policy's own draws
    OUTCOMES = 5  # the post-stay and later deaths, drawn at admission
    ADMISSION_TIME = 6  # the charted admission date
    ACTION_DRAWS = 7  # per window: the draws that sample a stochastic learned policy's actions


def random_stream(seed: int, stream: Stream, *index: int) -> np.random.Generator:
    """The generator of `stream` for a run's `seed` (and, for per-hour or per-window streams, the
    hour or window `index`)."""
    return np.random.default_rng([seed, int(stream), *index])


FIRST_STAY_ID = 200001
ADMISSION_EPOCH = np.datetime64("2100-01-01T00:00:00", "s")
# charted every hour of the stay; vitals hourly with some gaps; the lab panels below
ALWAYS_CHARTED = ("gender", "age", "elixhauser", "re_admission", "Weight_kg", "mechvent")
VITAL_COLUMNS = ("HR", "SysBP", "MeanBP", "DiaBP", "RR", "SpO2")
VITAL_MISSING = 0.03
DERIVED = ("Shock_Index", "PaO2_FiO2")
CHARTED_COLUMNS = (*FEATURE_COLUMNS, "output_hourly")
DECIMALS = {"Arterial_pH": 3, "Shock_Index": 3, "max_dose_vaso": 3, "Ionised_Ca": 3, "PaO2_FiO2": 1}
# panel: (columns, shortest and longest hours between two measurements)
LAB_PANELS = {
    "bedside": (("Temp_C", "GCS"), 2, 6),
    "blood_gas": (
        ("Arterial_pH", "paO2", "paCO2", "Arterial_BE", "HCO3", "Arterial_lactate", "Ionised_Ca"),
        4,
        12,
    ),
    "chemistry": (
        (
            "Potassium",
            "Sodium",
            "Chloride",
            "Glucose",
            "BUN",
            "Creatinine",
            "Magnesium",
            "Calcium",
            "CO2_mEqL",
        ),
        4,
        24,
    ),
    "blood_count": (("Hb", "WBC_count", "Platelets_count"), 6, 24),
    "coagulation": (("PTT", "PT", "INR"), 8, 24),
    "liver": (("SGOT", "SGPT", "Total_bili", "Albumin"), 12, 24),
}
FIO2_INTERVAL_OFF_VENT = (4, 12)
Z_95 = 1.959963984540054


@dataclass(frozen=True)
class RolloutResult:
    """True outcome of a policy on simulated patients (the ground truth that OPE estimates)."""

    policy: str
    n_patients: int
    mortality: float  # died_in_hosp
    mortality_ci: tuple[float, float]  # 95% Wilson interval
    mortality_90d: float
    mean_return: float  # mean of gamma^(T-1) * (+15 survived / -15 died), comparable with WDR
    return_ci: tuple[float, float]  # 95% normal interval (infinite for a single patient)
    mean_steps: float

    def to_dict(self) -> dict:
        return {
            "policy": self.policy,
            "n_patients": self.n_patients,
            "mortality": round(self.mortality, 5),
            "mortality_ci": [round(bound, 5) for bound in self.mortality_ci],
            "mortality_90d": round(self.mortality_90d, 5),
            "mean_return": round(self.mean_return, 4),
            "return_ci": [round(bound, 4) if np.isfinite(bound) else None for bound in self.return_ci],
            "mean_steps": round(self.mean_steps, 3),
        }


def generate_cohort(n_patients: int, seed: int, progress: Callable | None = None) -> pd.DataFrame:
    """The physician-treated cohort in the `hourly` format, sorted by (icustayid, charttime)."""
    return _simulate(n_patients, seed, "physician", None, progress).hourly


def rollout(
    policy: str | Policy,
    n_patients: int,
    seed: int,
    transform=None,
    gamma: float = 0.99,
    progress: Callable | None = None,
    action_distribution: Callable[[np.ndarray], np.ndarray] | None = None,
) -> RolloutResult:
    """Run `policy` in closed loop on `n_patients` new patients and score the hidden outcome.

    `policy` is a reference name (physician, no-treatment, random, oracle) or a fitted `Policy`,
    which then needs the run's fitted `transform` (CohortTransform): its states are built from the
    hourly observations with `aggregate_to_steps` + `transform.transform`, and its bins are given
    at `transform.iv_bin_median` / `vaso_bin_median`. The reference policies use those medians
    too when a transform is given, else the physician's (DEFAULT_*_BIN_MEDIAN).

    A learned policy treats with its greedy action, or, given `action_distribution` (the policy's
    inputs, normalised states [N, D] or their history (`sepsis_rl.policy.base`) -> probabilities
    [N, 25]), with an action sampled from it: seeded by `seed`, one uniform draw per patient and
    window, so two forms rolled out with one seed share the draws as they share the patients. A
    distribution with a `sample(inputs, uniforms) -> actions` method draws its actions itself from
    those uniforms (`PolicyForm.action_distribution`'s: the mixture by composition)."""
    check_discount(gamma)
    if action_distribution is not None and isinstance(policy, str):
        raise ParameterError("policy", f"{policy}: an action distribution applies to a learned policy only")
    name = policy if isinstance(policy, str) else type(policy).__name__
    outcome = _simulate(n_patients, seed, policy, transform, progress, action_distribution)
    died = outcome.died_in_hosp.astype(np.float64)
    returns = gamma ** (outcome.n_steps - 1) * TERMINAL_REWARD * (1.0 - 2.0 * died)
    half_width = Z_95 * returns.std(ddof=1) / np.sqrt(n_patients) if n_patients > 1 else np.inf
    return RolloutResult(
        policy=name,
        n_patients=n_patients,
        mortality=float(died.mean()),
        mortality_ci=wilson_interval(int(died.sum()), n_patients),
        mortality_90d=float(outcome.mortality_90d.mean()),
        mean_return=float(returns.mean()),
        return_ci=(float(returns.mean() - half_width), float(returns.mean() + half_width)),
        mean_steps=float(outcome.n_steps.mean()),
    )


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """95% Wilson score interval of a proportion (well-behaved near 0 and 1)."""
    p = successes / n
    centre = (p + z**2 / (2 * n)) / (1 + z**2 / n)
    half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / (1 + z**2 / n)
    return float(centre - half), float(centre + half)


@dataclass(frozen=True)
class _Simulation:
    hourly: pd.DataFrame
    died_in_hosp: np.ndarray
    mortality_90d: np.ndarray
    n_steps: np.ndarray


def latest_steps(history: pd.DataFrame, transform) -> pd.DataFrame:
    """Each stay's latest 4-hour step as a trajectory-table row (normalised state, raw features,
    SOFA), built from its hourly chart so far with `aggregate_to_steps` + `transform.transform`:
    what a learned policy reads. One row per stay, in stay order."""
    return transform.transform(aggregate_to_steps(history)).groupby(STAY_COLUMN, sort=True).tail(1)


def latest_inputs(
    history: pd.DataFrame, transform, columns: list[str], history_steps: int = 0
) -> tuple[pd.DataFrame, np.ndarray]:
    """`latest_steps`, and its `columns` with the `history_steps` steps before it as a policy with
    that history reads them (`sepsis_rl.data.views.history_states`, the actions those steps were
    given, zeros before admission): float32 [stays, k (len(columns) + 2) + len(columns)]."""
    steps = transform.transform(aggregate_to_steps(history))
    latest = steps.groupby(STAY_COLUMN, sort=True).cumcount(ascending=False).to_numpy() == 0
    inputs = history_states(
        steps[columns].to_numpy(np.float32),
        steps["action"].to_numpy(),
        steps[STAY_COLUMN].to_numpy(),
        history_steps,
    )
    return steps[latest], inputs[latest]


class LatestInputs:
    """What `latest_inputs` gives at each window of one closed loop, kept up to date window by
    window: a step's hourly rows are aggregated once, when its window has closed, its features
    carried forward from the stay's step before (as `aggregate_to_steps`' `complete_steps` does
    over the whole chart), and only the new step is transformed. The same numbers as
    `latest_inputs` on the chart so far (a test compares them), which re-aggregates every earlier
    hour at every window: quadratic in the stay's length, most of a learned policy's rollout."""

    def __init__(self, transform, columns: list[str], history_steps: int = 0) -> None:
        self.transform, self.columns, self.history_steps = transform, columns, history_steps
        self.closed_raw: pd.DataFrame | None = None  # the last closed window's raw steps (carry-forward)
        self.closed: list[pd.DataFrame] = []  # the last closed windows' rows of the trajectory table

    def __call__(self, view: WindowView) -> np.ndarray:
        """float32 [stays in the ICU, inputs], in `view.stay_index` order. Before the first window
        closes, the admission hour is step 0 (not kept: the closed window 0 replaces it)."""
        window = max(view.step - 1, 0)
        # one step a stay, every stay in the ICU has all its hours: no gap for complete_steps to fill
        raw = charted_steps(view.history(since_hour=window * HOURS_PER_STEP))
        if view.step == 0:
            recent = self.transform.transform(raw)
        else:
            if self.closed_raw is not None:  # complete_steps' carry-forward from the stay's previous step
                previous = self.closed_raw[self.closed_raw[STAY_COLUMN].isin(raw[STAY_COLUMN])]
                features = raw[FEATURE_LIST].to_numpy()  # float64, as aggregate_to_steps gives them
                carried = np.where(np.isnan(features), previous[FEATURE_LIST].to_numpy(), features)
                # one block in place of the features: pandas sets a list of columns one by one
                raw = pd.concat(
                    [
                        raw.drop(columns=FEATURE_LIST),
                        pd.DataFrame(carried, columns=FEATURE_LIST, index=raw.index),
                    ],
                    axis=1,
                )
            raw[STEP_COLUMN] = window
            self.closed_raw = raw
            # a policy with history reads its stay's history_steps steps before this one too
            earlier = self.closed[max(len(self.closed) - self.history_steps, 0) :]
            self.closed = [*earlier, self.transform.transform(raw)]
            recent = pd.concat(self.closed)
            recent = recent[recent[STAY_COLUMN].isin(raw[STAY_COLUMN])].sort_values(
                [STAY_COLUMN, STEP_COLUMN], kind="stable"
            )
        inputs = history_states(
            recent[self.columns].to_numpy(np.float32),
            recent["action"].to_numpy(),
            recent[STAY_COLUMN].to_numpy(),
            self.history_steps,
        )
        return inputs[recent[STEP_COLUMN].to_numpy() == window]


class _LearnedPolicy:
    """A fitted Policy in the loop: hourly chart -> its latest step's state, with the steps before
    it for a policy with history (LatestInputs) -> greedy bin (or a bin sampled from
    `action_distribution`) -> the bin's median doses."""

    def __init__(
        self,
        policy: Policy,
        transform,
        n_patients: int,
        seed: int,
        action_distribution: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> None:
        self.policy, self.transform = policy, transform
        self.n_patients, self.seed, self.action_distribution = n_patients, seed, action_distribution
        self.inputs = LatestInputs(transform, transform.state_columns, history_steps(policy))

    def doses(self, view: WindowView) -> tuple[np.ndarray, np.ndarray]:
        states = self.inputs(view)
        if self.action_distribution is None:
            action = np.asarray(self.policy.greedy_action(states), dtype=np.int64)
        else:
            action = self._sampled_action(states, view)
        if action.shape != (view.stay_index.shape[0],) or action.min() < 0 or action.max() >= N_ACTIONS:
            raise UserInputError(
                f"policy {type(self.policy).__name__}: greedy_action must give one bin 0..24 per state"
            )
        iv_bin, vaso_bin = bins_of(action)
        return self.transform.iv_bin_median[iv_bin], self.transform.vaso_bin_median[vaso_bin]

    def _sampled_action(self, states: np.ndarray, view: WindowView) -> np.ndarray:
        """One uniform per patient and window, drawn for every patient of the cohort (common random
        numbers): the distribution's own `sample(states, uniforms)` where it has one, else inverse-CDF
        sampling of its probabilities."""
        uniforms = random_stream(self.seed, Stream.ACTION_DRAWS, view.step).random(self.n_patients)[
            view.stay_index
        ]
        sample = getattr(self.action_distribution, "sample", None)
        if sample is not None:
            return np.asarray(sample(states, uniforms), dtype=np.int64)
        probabilities = np.asarray(self.action_distribution(states), dtype=np.float64)
        if (
            probabilities.shape != (len(states), N_ACTIONS)
            or not np.all(np.isfinite(probabilities))
            or (probabilities < 0).any()
            or not np.all(probabilities.sum(axis=1) > 0)
        ):
            raise UserInputError(
                f"policy {type(self.policy).__name__}: the action distribution must give "
                f"{N_ACTIONS} probabilities >= 0, not all 0, per state"
            )
        return sample_actions(probabilities, uniforms)


def _treating_policy(
    policy: str | Policy,
    n_patients: int,
    seed: int,
    transform,
    action_distribution: Callable[[np.ndarray], np.ndarray] | None = None,
):
    iv_median = DEFAULT_IV_BIN_MEDIAN if transform is None else np.asarray(transform.iv_bin_median)
    vaso_median = DEFAULT_VASO_BIN_MEDIAN if transform is None else np.asarray(transform.vaso_bin_median)
    rng = random_stream(seed, Stream.TREATING_POLICY)
    if isinstance(policy, str):
        if policy == "physician":
            return Physician(n_patients, rng)
        if policy == "no-treatment":
            return NoTreatment()
        if policy == "random":
            return RandomTreatment(iv_median, vaso_median, rng)
        if policy == "oracle":
            return Oracle(iv_median, vaso_median)
        names = ", ".join(REFERENCE_POLICIES)
        raise ParameterError("policy", f"unknown policy {policy!r} (use {names} or a policy folder)")
    if not isinstance(policy, Policy):
        raise ParameterError("policy", f"{type(policy).__name__} is not a Policy")
    if transform is None:
        raise ParameterError(
            "policy", "a learned policy needs the run's data/transform.json (run preprocess first)"
        )
    return _LearnedPolicy(policy, transform, n_patients, seed, action_distribution)


def _check_counts(n_patients: int, seed: int) -> None:
    if isinstance(n_patients, bool) or not isinstance(n_patients, (int, np.integer)) or n_patients < 1:
        raise ParameterError("patients", f"must be a whole number >= 1, got {n_patients!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ParameterError("seed", f"must be a whole number >= 0, got {seed!r}")


def _simulate(
    n_patients: int,
    seed: int,
    policy: str | Policy,
    transform,
    progress: Callable | None,
    action_distribution: Callable[[np.ndarray], np.ndarray] | None = None,
) -> _Simulation:
    _check_counts(n_patients, seed)
    treating = _treating_policy(policy, int(n_patients), seed, transform, action_distribution)
    loop = ClosedLoop(n_patients, seed)
    while not loop.finished:
        loop.treat(*treating.doses(loop.view()))
        if progress is not None:
            progress(loop.step, MAX_STEPS)
    return _Simulation(loop.hourly(), loop.died_in_hosp, loop.mortality_90d, loop.n_steps)


class ClosedLoop:
    """`n_patients` admitted together and treated one 4-hour window at a time: `view()` is what the
    treating policy reads before window `step`, `treat(fluid_4h, vaso)` gives that window's doses to
    the stays in the ICU and runs its four hours. `rollout`, `generate_cohort` and the gymnasium
    environment (`sepsis_rl.cohort.gym`) all drive this one loop."""

    def __init__(self, n_patients: int, seed: int) -> None:
        _check_counts(n_patients, seed)
        n = self.n = int(n_patients)
        self.seed = seed
        cohort_rng = random_stream(seed, Stream.PATIENTS)
        self.patients = physiology.sample_patients(n, cohort_rng)
        self.state = physiology.initial_state(self.patients, cohort_rng)
        self.chart = _Chart(n, random_stream(seed, Stream.CHART_SCHEDULE))
        self.in_icu = np.ones(n, dtype=bool)
        self.last_hour = np.full(n, MAX_HOURS - 1)
        self.died_in_icu = np.zeros(n, dtype=bool)
        self.post_stay_death, self.later_death = np.zeros(n), np.zeros(n)
        self.window_fluid, self.window_vaso, self.running_vaso = np.zeros(n), np.zeros(n), np.zeros(n)
        outcome_rng = random_stream(
            seed, Stream.OUTCOMES
        )  # drawn now: a stay's outcome is known when it ends
        self.outcome_draws = (outcome_rng.random(n), outcome_rng.random(n))
        self.step = 0  # the window treated next
        # the admission hour, charted before any treatment
        self.chart.record(
            0,
            np.arange(n),
            self.state,
            self.patients,
            self.running_vaso,
            random_stream(seed, Stream.MEASUREMENT, 0),
        )

    @property
    def finished(self) -> bool:
        return self.step >= MAX_STEPS or not self.in_icu.any()

    @property
    def died_in_hosp(self) -> np.ndarray:
        """Death in the ICU (P14) or after it (P15); final for the stays that have left."""
        return self.died_in_icu | (self.outcome_draws[0] < self.post_stay_death)

    @property
    def mortality_90d(self) -> np.ndarray:
        return self.died_in_hosp | (self.outcome_draws[1] < self.later_death)

    @property
    def n_steps(self) -> np.ndarray:
        """4-hour steps of each stay (so far, for the stays still in the ICU)."""
        return self.last_hour // HOURS_PER_STEP + 1

    def view(self) -> WindowView:
        active = np.flatnonzero(self.in_icu)
        return WindowView(
            step=self.step,
            stay_index=active,
            patients=physiology.take(self.patients, active),
            state=physiology.take(self.state, active),
            recent=self.chart.recent(active),
            last_known=self.chart.last_known(active),
            previous_fluid_ml=self.window_fluid[active],
            previous_vaso_dose=self.window_vaso[active],
            history=lambda since_hour=0: self.chart.history(active, since_hour),
        )

    def history(self, stay_index: np.ndarray) -> pd.DataFrame:
        """The hourly chart so far of the stays at `stay_index`, in the ICU or not."""
        return self.chart.history(stay_index)

    def treat(self, fluid_4h: np.ndarray, vaso: np.ndarray) -> None:
        """Give window `step`'s doses (mL over the 4 hours, mcg/kg/min) to the stays in the ICU, in
        `view().stay_index` order, and run its hours: some stays die or leave on the way."""
        n, seed, state, in_icu = self.n, self.seed, self.state, self.in_icu
        window_fluid, window_vaso = np.zeros(n), np.zeros(n)
        active = np.flatnonzero(in_icu)
        window_fluid[active], window_vaso[active] = fluid_4h, vaso
        for hour in range(self.step * HOURS_PER_STEP, (self.step + 1) * HOURS_PER_STEP):
            hour_rng = random_stream(
                seed, Stream.HOURLY_DYNAMICS, hour
            )  # drawn for all n: common random numbers
            noise = HourNoise.draw(n, hour_rng)
            leave_draws = hour_rng.random((2, n))
            active = np.flatnonzero(in_icu)
            if active.size == 0:
                break
            if hour > 0:
                self.chart.record(
                    hour,
                    active,
                    state,
                    self.patients,
                    self.running_vaso,
                    random_stream(seed, Stream.MEASUREMENT, hour),
                )
            fluid_ml = np.where(in_icu, window_fluid / HOURS_PER_STEP, 0.0)
            vaso_dose = np.where(in_icu, window_vaso, 0.0)
            mean_bp = physiology.mean_arterial_pressure(state, self.patients, vaso_dose)
            state, urine_ml = physiology.step_hour(state, self.patients, fluid_ml, vaso_dose, noise)
            self.chart.close_hour(active, fluid_ml[active], vaso_dose[active], urine_ml[active])
            self.running_vaso = vaso_dose
            dies = in_icu & (leave_draws[0] < physiology.death_hazard(state, self.patients))
            discharge = physiology.discharge_hazard(state, mean_bp, vaso_dose, hour)
            discharged = in_icu & ~dies & (leave_draws[1] < discharge)
            leaving = dies | discharged | (in_icu & (hour == MAX_HOURS - 1))
            self.last_hour[leaving] = hour
            self.died_in_icu |= dies
            self.post_stay_death[leaving] = physiology.post_stay_death_probability(state, self.patients)[
                leaving
            ]
            self.later_death[leaving] = physiology.later_death_probability(state, self.patients)[leaving]
            in_icu &= ~leaving
        self.chart.close_window()
        self.state, self.window_fluid, self.window_vaso = state, window_fluid, window_vaso
        self.step += 1

    def hourly(self) -> pd.DataFrame:
        """The whole chart in the `hourly` format with each stay's outcome (shifted admission dates, as MIMIC's)."""
        admission_hour = random_stream(self.seed, Stream.ADMISSION_TIME).integers(0, 60 * 365 * 24, self.n)
        admission = ADMISSION_EPOCH + admission_hour * np.timedelta64(1, "h")
        return self.chart.table(
            admission, {"died_in_hosp": self.died_in_hosp, "mortality_90d": self.mortality_90d}
        )


class _Chart:
    """The hourly chart of the stays in the ICU: which columns are measured when (labs are sparse),
    the derived columns, the last known values and each window's means (what the physician reads)."""

    def __init__(self, n: int, rng: np.random.Generator) -> None:
        self.rng = rng
        admission_drawn = rng.random((len(LAB_PANELS), n)) < 0.85
        self.next_lab = np.where(admission_drawn, 0, rng.integers(1, 7, (len(LAB_PANELS), n)))
        self.next_fio2 = np.zeros(n, dtype=np.int64)
        self.rows: list[dict[str, np.ndarray]] = []  # one per hour: "stay", "hour" and the columns
        self.known = {column: np.full(n, np.nan) for column in CHARTED_COLUMNS}
        self.window_sum = {column: np.zeros(n) for column in CHARTED_COLUMNS}
        self.window_count = {column: np.zeros(n) for column in CHARTED_COLUMNS}
        self.previous_window: dict[str, np.ndarray] | None = None
        self.fluid_total, self.urine_total = np.zeros(n), np.zeros(n)

    def _measured(self, hour: int, active: np.ndarray, mechvent: np.ndarray) -> dict[str, np.ndarray]:
        masks = {column: np.ones(active.size, dtype=bool) for column in ALWAYS_CHARTED}
        for column in VITAL_COLUMNS:
            masks[column] = self.rng.random(active.size) >= VITAL_MISSING
        for panel, (columns, shortest, longest) in enumerate(LAB_PANELS.values()):
            due = self.next_lab[panel, active] <= hour
            self.next_lab[panel, active[due]] = hour + self.rng.integers(
                shortest, longest + 1, int(due.sum())
            )
            masks.update(dict.fromkeys(columns, due))
        fio2_due = mechvent | (self.next_fio2[active] <= hour)
        self.next_fio2[active[fio2_due]] = hour + self.rng.integers(
            *FIO2_INTERVAL_OFF_VENT, int(fio2_due.sum())
        )
        masks["FiO2_1"] = fio2_due
        return masks

    def record(self, hour, active, state, patients, running_vaso, rng) -> None:
        """Chart the start of `hour` for the `active` stays (doses and urine come at its end)."""
        sub_state = physiology.take(state, active)
        values = physiology.observe(sub_state, physiology.take(patients, active), running_vaso[active], rng)
        masks = self._measured(hour, active, sub_state.mechvent)
        row = {"stay": active, "hour": np.full(active.size, hour)}
        row.update({column: np.where(masks[column], values[column], np.nan) for column in values})
        fio2 = np.where(masks["FiO2_1"], row["FiO2_1"], self.known["FiO2_1"][active])
        row["Shock_Index"] = row["HR"] / row["SysBP"]
        row["PaO2_FiO2"] = row["paO2"] / fio2  # with the last charted FiO2, as the extraction does
        row.update({column: np.zeros(active.size) for column in HOURLY_DOSE_COLUMNS})
        row.update(
            output_total=self.urine_total[active].copy(),
            cumulated_balance=self.fluid_total[active] - self.urine_total[active],
        )
        self.rows.append(row)
        self._note(
            active, row, [column for column in CHARTED_COLUMNS if column in values or column in DERIVED]
        )

    def close_hour(self, active, fluid_ml, vaso_dose, urine_ml) -> None:
        """The hour's doses and urine; the running totals include this hour."""
        self.fluid_total[active] += fluid_ml
        self.urine_total[active] += urine_ml
        row = self.rows[-1]
        row.update(
            input_hourly=fluid_ml,
            max_dose_vaso=vaso_dose,
            output_hourly=urine_ml,
            output_total=self.urine_total[active].copy(),
            cumulated_balance=self.fluid_total[active] - self.urine_total[active],
        )
        self._note(active, row, ["output_hourly", "output_total", "cumulated_balance"])

    def _note(self, active, row, columns) -> None:
        for column in columns:
            values = row[column]
            seen = ~np.isnan(values)
            self.known[column][active[seen]] = values[seen]
            self.window_sum[column][active[seen]] += values[seen]
            self.window_count[column][active[seen]] += 1

    def close_window(self) -> None:
        with np.errstate(invalid="ignore", divide="ignore"):
            self.previous_window = {c: self.window_sum[c] / self.window_count[c] for c in CHARTED_COLUMNS}
        for column in CHARTED_COLUMNS:
            self.window_sum[column][:] = 0.0
            self.window_count[column][:] = 0.0

    def recent(self, active) -> dict[str, np.ndarray]:
        """Means over the previous window (before the first one closes: over the admission hour)."""
        if self.previous_window is None:
            with np.errstate(invalid="ignore", divide="ignore"):
                return {c: self.window_sum[c][active] / self.window_count[c][active] for c in CHARTED_COLUMNS}
        return {column: means[active] for column, means in self.previous_window.items()}

    def last_known(self, active) -> dict[str, np.ndarray]:
        return {column: values[active] for column, values in self.known.items()}

    def history(self, active, since_hour: int = 0) -> pd.DataFrame:
        """The chart so far of the `active` stays in the hourly format (no outcome columns), from
        `since_hour` on."""
        rows = self.rows[since_hour:]  # one row dict per hour, hour 0 first
        return self._frame(rows, np.isin(np.concatenate([row["stay"] for row in rows]), active), None, {})

    def table(self, admission: np.ndarray, outcomes: dict[str, np.ndarray]) -> pd.DataFrame:
        """The whole chart in the hourly format with the outcome of each stay."""
        return self._frame(self.rows, None, admission, outcomes)

    def _frame(self, rows, keep, admission, outcomes) -> pd.DataFrame:
        stay = np.concatenate([row["stay"] for row in rows])
        hour = np.concatenate([row["hour"] for row in rows])
        order = np.lexsort((hour, stay))
        if keep is not None:
            order = order[keep[order]]
        stay, hour = stay[order], hour[order]
        if admission is None:  # the closed loop: any fixed admission time will do
            admission = np.full(stay.max() + 1, ADMISSION_EPOCH)
        frame = {
            STAY_COLUMN: (FIRST_STAY_ID + stay).astype(np.int64),
            TIME_COLUMN: (admission[stay] + hour * np.timedelta64(1, "h")).astype("datetime64[ns]"),
        }
        for column in HOURLY_COLUMNS[2:]:
            values = np.concatenate([row[column] for row in rows])[order]
            frame[column] = np.round(values, DECIMALS.get(column, 2)).astype(np.float32)
        for column, per_stay in outcomes.items():
            frame[column] = per_stay[stay].astype(np.int64)
        return pd.DataFrame(frame)
