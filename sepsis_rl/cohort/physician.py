"""Who treats the simulated patients: the physician (behaviour policy) and reference policies.

Every treating policy decides, at the start of each 4-hour window, the doses of that window:
the total IV fluid (mL over the 4 hours) and the vasopressor rate (mcg/kg/min) for N patients at
once, from a `WindowView` of what is known at that moment.

- `Physician`: stochastic and sensible (more fluid for low MAP, high lactate, low urine output;
  vasopressors for persistent hypotension) but imperfect: it sees only the last window's
  observations (it lags), it cannot see fluid responsiveness or vasopressor sensitivity (so it
  keeps filling non-responders), it has per-stay habits and inertia, and it stops fluids only
  once the balance is high.
- `NoTreatment`, `RandomTreatment` (uniform over the 25 bins) and `Oracle`, which sees the hidden
  state and picks the bin with the best deterministic 4-hour look-ahead of the physiology.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import pandas as pd

from sepsis_rl.actions import N_ACTIONS, bins_of
from sepsis_rl.cohort import physiology
from sepsis_rl.cohort.physiology import HiddenState, HourNoise, Patients

STEP_HOURS = 4
# Bin medians of the physician's doses (bin 0 = none, 1..4 = quartiles of the non-zero doses):
# fluid in mL per 4 h, vasopressor in mcg/kg/min. Used by the reference policies when no fitted
# transform is given: the bins fitted on generate_cohort(10000, seed=0) (as preprocess fits them);
# tests/cohort/test_sim_physician.py checks them against another cohort.
DEFAULT_IV_BIN_MEDIAN = np.array([0.0, 32.0, 64.0, 220.0, 680.0])
DEFAULT_VASO_BIN_MEDIAN = np.array([0.0, 0.047, 0.086, 0.153, 0.462])


@dataclass(frozen=True)
class WindowView:
    """What is known at the start of window `step` about the n patients still in the ICU.

    `recent` holds each observed column's mean over the previous window (for step 0: the
    admission hour), `last_known` its last measured value (NaN if never measured). `state` and
    the hidden traits of `patients` are there for the oracle only; `history(since_hour=0)` builds
    the hourly chart so far of these stays, from that hour on (for a learned policy's state).
    """

    step: int
    stay_index: np.ndarray  # positions of these patients in the cohort
    patients: Patients
    state: HiddenState
    recent: dict[str, np.ndarray]
    last_known: dict[str, np.ndarray]
    previous_fluid_ml: np.ndarray  # total of the previous window
    previous_vaso_dose: np.ndarray
    history: Callable[..., pd.DataFrame]


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


class Physician:
    """The behaviour policy of the cohort. Habits are drawn per stay when it is created."""

    def __init__(self, n_patients: int, rng: np.random.Generator) -> None:
        self.rng = rng
        self.fluid_habit = rng.normal(0.0, 0.7, n_patients)  # some clinicians fill more
        self.volume_habit = rng.lognormal(0.0, 0.35, n_patients)
        self.vaso_habit = rng.normal(0.0, 0.8, n_patients)

    def doses(self, view: WindowView) -> tuple[np.ndarray, np.ndarray]:
        n = view.stay_index.shape[0]
        weight = view.patients.weight_kg
        mean_bp = np.nan_to_num(view.recent["MeanBP"], nan=75.0)
        lactate = np.nan_to_num(view.last_known["Arterial_lactate"], nan=2.0)
        urine_per_kg_hour = np.nan_to_num(view.recent["output_hourly"], nan=60.0) / weight
        balance_litres = np.nan_to_num(view.last_known["cumulated_balance"], nan=0.0) / 1000.0
        pf_ratio = np.nan_to_num(view.last_known["PaO2_FiO2"], nan=300.0)
        shock = (65.0 - mean_bp) / 10.0
        on_fluid = view.previous_fluid_ml > 0
        on_vaso = view.previous_vaso_dose > 0

        fluid_logit = (
            -0.9
            + 1.2 * shock
            + 0.4 * (lactate - 2.0)
            + 1.2 * (0.5 - urine_per_kg_hour)
            - 0.25 * balance_litres
            - 0.5 * (pf_ratio < 200)
            + 0.8 * on_fluid
            + self.fluid_habit[view.stay_index]
        )
        bolus = self.rng.random(n) < _sigmoid(fluid_logit)
        bolus_ml = (
            self.rng.lognormal(np.log(300.0), 0.75, n)
            * self.volume_habit[view.stay_index]
            * np.exp(0.35 * np.clip(shock, 0, 3) + 0.1 * np.clip(lactate - 2.0, 0, 5))
        )
        maintenance = ~bolus & (self.rng.random(n) < 0.45)
        maintenance_ml = self.rng.lognormal(np.log(45.0), 0.5, n)
        fluid_ml = np.where(bolus, bolus_ml, np.where(maintenance, maintenance_ml, 0.0))

        vaso_logit = (
            -3.0
            + 1.4 * shock
            + 3.0 * on_vaso
            + 0.25 * (lactate - 2.0)
            + 0.3 * (balance_litres > 2.0)
            + self.vaso_habit[view.stay_index]
        )
        vaso = self.rng.random(n) < _sigmoid(vaso_logit)
        # titrate up while hypotensive, wean once MAP is comfortably above target
        titrated = view.previous_vaso_dose * np.exp(0.25 * np.clip(shock, -2, 2) + self.rng.normal(0, 0.2, n))
        started = self.rng.lognormal(np.log(0.07), 0.6, n) * np.exp(0.25 * np.clip(shock, 0, 3))
        vaso_dose = np.where(on_vaso, titrated, started)
        vaso_dose = np.where(vaso & (vaso_dose >= 0.02), np.minimum(vaso_dose, 1.0), 0.0)
        return np.round(fluid_ml, 1), np.round(vaso_dose, 3)


class NoTreatment:
    def doses(self, view: WindowView) -> tuple[np.ndarray, np.ndarray]:
        n = view.stay_index.shape[0]
        return np.zeros(n), np.zeros(n)


class RandomTreatment:
    """Each window, one of the 25 bins uniformly at random, given at the bin's median doses."""

    def __init__(
        self, iv_bin_median: np.ndarray, vaso_bin_median: np.ndarray, rng: np.random.Generator
    ) -> None:
        self.iv_bin_median, self.vaso_bin_median, self.rng = iv_bin_median, vaso_bin_median, rng

    def doses(self, view: WindowView) -> tuple[np.ndarray, np.ndarray]:
        action = self.rng.integers(0, N_ACTIONS, view.stay_index.shape[0])
        iv_bin, vaso_bin = bins_of(action)
        return self.iv_bin_median[iv_bin], self.vaso_bin_median[vaso_bin]


class Oracle:
    """Sees the hidden state: tries all 25 bins on a noise-free copy of each patient for the 4 hours
    and keeps the one with the lowest death log-hazard at the end (P14), i.e. least new damage."""

    def __init__(self, iv_bin_median: np.ndarray, vaso_bin_median: np.ndarray) -> None:
        self.iv_bin_median, self.vaso_bin_median = iv_bin_median, vaso_bin_median

    def doses(self, view: WindowView) -> tuple[np.ndarray, np.ndarray]:
        n = view.stay_index.shape[0]
        copies = np.tile(np.arange(n), N_ACTIONS)  # action-major: copy a*n + i is patient i, action a
        action = np.repeat(np.arange(N_ACTIONS), n)
        patients, state = physiology.take(view.patients, copies), physiology.take(view.state, copies)
        iv_bin, vaso_bin = bins_of(action)
        fluid_per_hour = self.iv_bin_median[iv_bin] / STEP_HOURS
        vaso_dose = self.vaso_bin_median[vaso_bin]
        for _ in range(STEP_HOURS):
            state, _ = physiology.step_hour(
                state, patients, fluid_per_hour, vaso_dose, HourNoise.zero(copies.size)
            )
        mean_bp = physiology.mean_arterial_pressure(state, patients, vaso_dose)
        # the look-ahead ends with the window; the remaining hypotension and overload are what the
        # next hours will turn into damage, so they count too
        cost = (
            0.42 * state.total_damage
            + 0.15 * np.maximum(state.lactate - 2.0, 0.0)
            + 0.4 * physiology.hypoperfusion(mean_bp, state.volume)
            + 0.1 * np.maximum(state.volume - 1.5, 0.0)
        )
        best = cost.reshape(N_ACTIONS, n).argmin(axis=0)
        iv_bin, vaso_bin = bins_of(best)
        return self.iv_bin_median[iv_bin], self.vaso_bin_median[vaso_bin]
