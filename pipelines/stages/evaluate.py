"""Stage `evaluate`: policies -> DIR/eval/<name>/{report.md, report.json, steps.parquet, timing.json, figures/*.png}.

Off-policy evaluation on the test split against the KNN physician policy fitted on train (k chosen
on val, the neighbour counts cached per run and split: pipelines/run/behaviour_cache.py), always on the
real outcome reward (`reward_terminal`, or `reward_hand`) with gamma 0.99, never on a learned
reward. What is evaluated is one form of each policy (greedy, softmax, or the mixture with the
physicians), and the ground-truth rollout treats with that same form. Policy folders that differ
only by their `-s<seed>` suffix form one row: the mean +- sd over seeds, and a bootstrap interval
of that seed-mean (the same patient resamples for every seed and estimator); `pool_seeds` off
gives each folder its own row, the numbers it has when evaluated alone. The headline says
"cannot tell" where the effective sample size is small or the interval overlaps the physician's.
`protocol = "paper"` adds the paper's own number beside ours: WDR with the policy's own Q and
softmax(Q), on the learned reward it was trained on, each stay clipped to [-15, 15].
With `ground_truth`, the data must come from the simulator, and each policy's true mortality is
measured by closed-loop rollout on new simulated patients: that of its greedy form, the policy that
would be deployed (the primary truth), and, where the evaluated form is another, that form's beside
it, which is what the estimates estimate. The physician row's truth is the simulated physicians';
the KNN physician model (the pi_b of every ratio and of the mixture) is rolled out too, sampling its
own action shares, in a row of its own (`physician_model`). On a run logged on ICU-Sepsis
(`preprocess --source icu-sepsis`) the same truths are exact, by dynamic programming on its MDP
(`IcuSepsisTruth`), with the physicians', random and optimal policies as references; a policy
with history (d3qn-h, tql-history) has no per-state distribution, and its truth is sampled on
`ground_truth_patients` stays of the MDP (`sampled_outcome`).
timing.json (apart from report.json, which the same inputs reproduce to the bit) says where the
wall time went, by phase, and how many FQE fits were made and how many read from the run's cache.
"""

from __future__ import annotations

import glob
import json
import re
import time
import warnings
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, get_args

import numpy as np
import pandas as pd

from pipelines.run.artifacts import (
    RunFolder,
    record_stage,
    save_figure,
    write_json,
    write_parquet,
    write_text,
)
from pipelines.run.behaviour_cache import RunPhysician, fit_run_physician
from pipelines.run.fqe_cache import FQERequest, RunFQE, folder_identity
from pipelines.run.ope_accuracy import measured, trust_line
from pipelines.run.progress import progress_bar
from pipelines.run.provenance import require_policy_of_run
from pipelines.stages.config import EvaluateConfig
from sepsis_rl.actions import IV_FLUID, N_BINS, VASOPRESSOR
from sepsis_rl.cohort.icu_sepsis import (
    IcuSepsisMDP,
    TrueOutcome,
    load_icu_sepsis,
    policy_outcome,
    reference_policies,
    true_outcome,
)
from sepsis_rl.cohort.simulator import rollout
from sepsis_rl.data.schema import DIED_COLUMN, reward_column
from sepsis_rl.data.table import read_trajectories, require_state_columns
from sepsis_rl.data.views import LoggedSteps, StepLayout, discounted_returns, logged_steps
from sepsis_rl.errors import UserInputError
from sepsis_rl.evaluation.bootstrap import BootstrapResult, bootstrap, with_model_error
from sepsis_rl.evaluation.config import MODEL_ESTIMATORS, PAPER_N_NEIGHBORS
from sepsis_rl.evaluation.diagnostics import diagnose
from sepsis_rl.evaluation.estimators import (
    ESTIMATORS,
    GAMMA,
    REWARD_BOUND,
    OffPolicyTerms,
    effective_sample_size,
    estimator_weights,
    observed_value,
)
from sepsis_rl.evaluation.forms import FormDistribution, PolicyForm
from sepsis_rl.evaluation.mortality import MortalityCurve, estimated_mortality, fit_mortality_curve
from sepsis_rl.evaluation.off_policy import EvaluationInput, ModelTerms, PolicyEvaluation, evaluate_policy
from sepsis_rl.evaluation.paper_protocol import paper_behaviour, paper_wdr
from sepsis_rl.evaluation.plots import (
    action_bar_chart,
    action_counts,
    action_heatmaps,
    mortality_curve_plot,
    reliability_plot,
)
from sepsis_rl.evaluation.verdict import (
    MIN_TEST_STAYS,
    Rule,
    Verdict,
    feasible_return_range,
    is_outside,
    is_small_ess,
    verdict,
)
from sepsis_rl.features.rewards import HandRewardConfig
from sepsis_rl.features.transform import CohortTransform
from sepsis_rl.markdown import markdown_table, number, percent
from sepsis_rl.policy.base import Policy, history_steps, logged_inputs
from sepsis_rl.policy.registry import load_policy
from sepsis_rl.runtime import resolve_device, seed_everything

# the phases timing.json splits evaluate's wall time into (`_timed`), "other" being the rest
EVALUATE_PHASES = ("physician", "fqe", "paper_protocol", "ground_truth", "other")
PHYSICIAN_MODEL = "physician model (KNN)"  # the KNN pi_b rolled out as a policy of its own
SEED_SUFFIX = re.compile(r"(?P<group>.+)-s(?P<seed>\d+)")
# the headline's advice for each rule of the verdict that a policy fails
WHAT_WOULD_HELP = {
    "test stays": f"more test stays (at least {MIN_TEST_STAYS}: more patients, or a larger `test_fraction`)",
    "ess": "a softer form (`--policy-form mixture` with a larger `--mixture-eps`, or `softmax` with a higher "
    "`--temperature`) raises the ESS",
    "feasible range": "an estimate outside the possible returns is the estimator's error: read the other "
    "estimators beside it",
    "overlap": "more test stays narrow the intervals",
}


@dataclass
class EstimateSummary:
    """One estimator of one report row: the estimate (mean over seeds) with its spread, interval and weights."""

    value: float
    value_sd: float | None  # sd over seeds (0 for one seed; None for the physician's observed value)
    interval: list[float]  # 95%: [low, high], of the seed-mean
    lower_bound: float  # the 5th percentile: a one-sided 95% lower bound
    max_weight: float  # the largest normalised stay weight (mean over seeds)
    ess: float  # Kish's effective sample size (mean over seeds)
    per_seed: list[float] | None = None  # each seed's estimate (None for the physician)
    outside_feasible_range: bool = False  # the value is a return no stay of the data can have

    def to_dict(self) -> dict[str, Any]:
        values = {"value": self.value, "value_sd": self.value_sd}
        if self.per_seed is not None:
            values["per_seed"] = self.per_seed
        return {
            **values,
            "interval": self.interval,
            "lower_bound": self.lower_bound,
            "max_weight": self.max_weight,
            "ess": self.ess,
            "outside_feasible_range": self.outside_feasible_range,
        }


@dataclass(frozen=True)
class GroundTruth:
    """A row's true outcome by closed-loop rollout (the mean over its seeds)."""

    mortality: float
    mortality_ci: list[float]
    mean_return: float


@dataclass
class ReportRow:
    """One row of the report: the physicians, or one policy group over its seeds."""

    policy: str  # the group's name (folders less their -s<seed>), or "physician"
    folders: list[str]  # its policy folders (none for the physician)
    headline: EstimateSummary  # the headline estimator's (the physician's: the observed value)
    estimators: dict[str, EstimateSummary]  # every estimator reported (the physician's: "observed")
    estimated_mortality: float  # the headline value through the mortality map
    estimated_mortality_interval: list[float]
    small_ess: bool = False  # the headline's ESS below the threshold (or undefined)
    observed_mortality: float | None = None  # the physician's row: the test stays' mortality
    paper_wdr: list[float] | None = (
        None  # with --protocol paper: the paper's number per seed with a Q-function
    )
    diagnostics: dict[str, float | None] | None = None  # policies: why it ranks where it does
    truth: GroundTruth | None = None  # with --ground-truth: of the evaluated form
    greedy_truth: GroundTruth | None = None  # with --ground-truth: of the greedy form (the deployed policy)
    verdict: Verdict | None = None  # policies: against the physicians

    @property
    def is_physician(self) -> bool:
        return not self.folders

    @property
    def seeds(self) -> int:
        return len(self.folders)

    @property
    def value(self) -> float:
        return self.headline.value

    @property
    def interval(self) -> list[float]:
        return self.headline.interval

    @property
    def ess(self) -> float:
        return self.headline.ess

    @property
    def paper_value(self) -> float | None:
        """The paper's number, the mean over the seeds that have one (None: no seed has a Q-function)."""
        return float(np.mean(self.paper_wdr)) if self.paper_wdr else None

    def estimate(self, estimator: str) -> float:
        """An estimator's value; every one is the observed value for the physician (every ratio is 1)."""
        return self.headline.value if self.is_physician else self.estimators[estimator].value

    def to_dict(self) -> dict[str, Any]:
        """The row as report.json holds it."""
        values = {
            "policy": self.policy,
            "folders": self.folders,
            "seeds": self.seeds,
            **self.headline.to_dict(),
            "per_seed": self.headline.per_seed or [],
            "wis": self.estimate("wis"),
            "per_horizon_wis": self.estimate("per_horizon_wis"),
            "small_ess": self.small_ess,
            "estimators": {name: summary.to_dict() for name, summary in self.estimators.items()},
            "estimated_mortality": self.estimated_mortality,
            "estimated_mortality_interval": self.estimated_mortality_interval,
        }
        if self.observed_mortality is not None:
            values["observed_mortality"] = self.observed_mortality
        if self.paper_wdr is not None:
            values["paper_wdr"] = self.paper_value
            values["paper_wdr_sd"] = (
                float(np.std(self.paper_wdr, ddof=1)) if len(self.paper_wdr) > 1 else None
            )
        if self.diagnostics is not None:
            values["diagnostics"] = self.diagnostics
        if self.verdict is not None:
            values["verdict"] = self.verdict.to_dict()
        if self.truth is not None:
            values |= {
                "true_mortality": self.truth.mortality,
                "true_mortality_ci": self.truth.mortality_ci,
                "true_return": self.truth.mean_return,
                "mortality_difference": self.estimated_mortality - self.truth.mortality,
                "value_difference": self.value - self.truth.mean_return,
            }
        if self.greedy_truth is not None:
            values |= {
                "greedy_true_mortality": self.greedy_truth.mortality,
                "greedy_true_mortality_ci": self.greedy_truth.mortality_ci,
                "greedy_true_return": self.greedy_truth.mean_return,
            }
        return values


def run_evaluate(config: EvaluateConfig, run: RunFolder, quiet: bool = False) -> dict[str, Any]:
    """Fit pi_b, evaluate every policy folder, write the report, steps table and figures."""
    started = time.perf_counter()
    seconds: dict[str, float] = {}
    seed_everything(config.seed)
    device = str(resolve_device(config.device))
    reward = reward_column(config.eval_reward)
    paths = {split: run.require(run.split(split), "preprocess") for split in ("train", "val", "test")}
    tables = {split: read_trajectories(path, [reward, DIED_COLUMN]) for split, path in paths.items()}
    state_columns = tables["train"].state_columns
    require_state_columns([tables["val"], tables["test"]], state_columns, tables["train"].source)
    train, val, test = (logged_steps(tables[split], reward) for split in ("train", "val", "test"))
    frames = {split: table.frame for split, table in tables.items()}
    folders = resolve_policy_folders(config.policies, run)
    for folder in folders:
        _check_state_columns(folder, state_columns, paths["test"])
    policies = {folder: load_policy(folder, device=device) for folder in folders}
    for folder in folders:
        require_policy_of_run(folder, run)
    truth_source = _ground_truth_source(run) if config.ground_truth else None
    out = run.eval / config.name
    if (out / "report.json").is_file():
        warnings.warn(f"evaluate: replaces the report in {out}", UserWarning, stacklevel=2)
    form = config.form

    with _timed(seconds, "physician"):
        physician = fit_run_physician(run, train, val, config.behaviour, device, quiet)
        pi_b_all = physician.probabilities("test", test)
    pi_b = pi_b_all[np.arange(len(test.actions)), test.actions]  # the logged action's probability
    physician_terms = OffPolicyTerms.from_rows(test.layout, test.rewards, pi_b, pi_b)
    died = _stay_outcome(frames["test"], test.layout)
    stay_returns = discounted_returns(physician_terms.rewards, GAMMA)[:, 0]
    curve = fit_mortality_curve(stay_returns, died)
    feasible = feasible_return_range(test.rewards, test.layout, GAMMA)
    fqe = RunFQE(
        run,
        train,
        test,
        reward,
        physician,
        config.fqe,
        config.seed,
        device,
        quiet,
    )
    # every policy's fit and refits from the cache, those missing fitted as one stacked network
    with _timed(seconds, "fqe"):
        fits = (
            fqe.model_terms(
                [
                    FQERequest(folder.name, folder_identity(folder), policy, form, range(1 + config.refits))
                    for folder, policy in policies.items()
                ]
            )
            if config.wdr and config.q_model == "fqe"
            else [[None]] * len(policies)
        )
    evaluations = {
        folder: _evaluate_folder(
            folder, policy, config, train, test, pi_b, policy_fits, pi_b_all if form.needs_behaviour else None
        )
        for (folder, policy), policy_fits in zip(policies.items(), fits)
    }
    with _timed(seconds, "paper_protocol"):
        paper = (
            paper_protocol(run, policies, physician, train, test, state_columns, device)
            if config.protocol == "paper"
            else {}
        )

    resamples = dict(n_patients=test.layout.shape[0], n_resamples=config.bootstrap, seed=config.seed)
    mortality_data = dict(mapping=config.mortality_map, returns=stay_returns, died=died)

    def mortality_of(value: float) -> float:
        """The report's map at one value (fitted to every test stay): what the tables' point
        estimates and figures/mortality.png both read."""
        return float(estimated_mortality(values=value, **mortality_data)[0])

    # a row per seed group (mean over its seeds), or per folder
    groups = group_by_seed(folders) if config.pool_seeds else {folder.name: [folder] for folder in folders}
    rows = [_physician_row(physician_terms, config, mortality_data, resamples)]
    rows += [
        _group_row(
            group,
            [evaluations[folder] for folder in members],
            members,
            config,
            mortality_data,
            resamples,
            [paper[folder] for folder in members if folder in paper],
            feasible,
        )
        for group, members in groups.items()
    ]
    for row in rows[1:]:
        row.verdict = verdict(
            row.value,
            row.interval,
            rows[0].interval,
            row.ess,
            test.layout.shape[0],
            config.small_ess_fraction,
            feasible,
        )
    _add_diagnostics(rows, policies, run, test, pi_b_all)
    with _timed(seconds, "ground_truth"):
        physician_model = (
            _add_ground_truth(rows, policies, config, truth_source, physician, quiet)
            if config.ground_truth
            else None
        )

    figures = _write_figures(
        out,
        rows,
        test,
        evaluations,
        groups,
        curve,
        mortality_of,
        physician,
        run,
        config,
    )
    steps_path = write_parquet(out / "steps.parquet", _steps_table(frames["test"], test, pi_b, evaluations))
    report = {
        "run": str(run.root),
        "estimator": config.headline_estimator,
        "estimators": config.estimators,
        "eval_reward": reward,
        "gamma": GAMMA,
        "q_model": config.q_model if config.wdr else None,
        "form": form.describe(),
        "policy_form": form.name,
        "temperature": config.temperature,
        "mixture_eps": config.mixture_eps,
        "clip_stays": REWARD_BOUND if config.clip_stays else None,
        "protocol": config.protocol,
        "mortality_map": config.mortality_map,
        "test_stays": int(test.layout.shape[0]),
        "test_steps": len(test.actions),
        "small_ess": config.small_ess_fraction * test.layout.shape[0],
        "min_test_stays": MIN_TEST_STAYS,
        "feasible_return_range": list(feasible),
        "behaviour": {**config.behaviour.model_dump(), **physician.selection.to_dict()},
        "bootstrap": config.bootstrap,
        "rows": [row.to_dict() for row in rows],
        **({"physician_model": physician_model} if physician_model is not None else {}),
        "mortality_curve": curve.to_dict(),
        "figures": [str(path.relative_to(out)) for path in figures],
        "steps": str(steps_path.relative_to(out)),
        "warnings": _setting_warnings(config, train, test, curve)
        + _selection_warnings(physician)
        + _impossible_value_warnings(rows, config.headline_estimator, feasible),
    }
    report["headline"] = _headline(rows, report)
    report["trust"] = _trust(config, form)
    json_path = write_json(out / "report.json", finite_or_none(report))
    markdown_path = write_text(out / "report.md", _markdown(finite_or_none(report), rows))
    total = time.perf_counter() - started
    timing = {
        "seconds": {**seconds, "other": total - sum(seconds.values()), "total": total},
        "fqe_fits": {"fitted": fqe.fitted, "cached": fqe.cached},
    }
    timing_path = write_json(out / "timing.json", timing)
    inputs = [*paths.values()] + [
        folder / name for folder in folders for name in ("config.json", "weights.pt")
    ]
    record_stage(
        run,
        "evaluate",
        config,
        config.seed,
        inputs=inputs,
        outputs=[json_path, markdown_path, steps_path, timing_path, *figures],
    )
    summary = {row.policy: _summary_line(row, report["estimator"]) for row in rows}
    if physician_model is not None:
        summary[PHYSICIAN_MODEL] = f"true {percent(physician_model['true_mortality'])}"
    return {"headline": report["headline"], **summary, "report": str(markdown_path)}


@contextmanager
def _timed(seconds: dict[str, float], phase: str):
    """Adds the wall time of the block to `seconds[phase]`."""
    started = time.perf_counter()
    try:
        yield
    finally:
        seconds[phase] = seconds.get(phase, 0.0) + time.perf_counter() - started


def _setting_warnings(
    config: EvaluateConfig, train: LoggedSteps, test: LoggedSteps, curve: MortalityCurve
) -> list[str]:
    """Settings and data under which an estimate is known to be off."""
    warnings = []
    n_test = test.layout.shape[0]
    if n_test < MIN_TEST_STAYS:
        warnings.append(
            f"The test split has {n_test} stays, fewer than the {MIN_TEST_STAYS} a bootstrap interval "
            "needs to mean anything: every policy is 'cannot tell' (preprocess more stays, or raise "
            "`test_fraction`)."
        )
    longest = train.layout.shape[1]
    if config.wdr and config.q_model == "fqe" and config.fqe.n_iterations < longest:
        warnings.append(
            f"FQE ran {config.fqe.n_iterations} iterations but stays last up to {longest} steps: "
            "Q-hat has not propagated the outcome back to the first steps (raise fqe.n_iterations)."
        )
    if curve.degenerate:
        consequence = (
            "and the bins map used here is only the value rescaled"
            if config.mortality_map == "bins"
            else f"and this report maps values with the fitted `{config.mortality_map}` map instead"
        )
        warnings.append(
            "The 30-bin return -> mortality curve is degenerate: every filled bin is 0% or 100% (the "
            "returns separate deaths from survivors, as terminal-only rewards do), so between the two "
            f"clusters it is a straight line, {consequence}."
        )
    return warnings


def _impossible_value_warnings(
    rows: list[ReportRow], headline: str, feasible: tuple[float, float]
) -> list[str]:
    """Every estimate outside the returns the data allows: the estimator is off there, and the
    mortality map read at such a value is an extrapolation, not a reading."""
    span = _interval(list(feasible))
    warnings = []
    for row in rows[1:]:
        for name, summary in row.estimators.items():
            if not summary.outside_feasible_range:
                continue
            mortality = (
                f"; its estimated mortality {percent(row.estimated_mortality)} is the map read outside the data"
                if name == headline
                else ""
            )
            warnings.append(
                f"**{row.policy}**: {name} {number(summary.value)} lies outside the returns possible on "
                f"this data {span} (each step's reward within its column's range, a stay ending either way, "
                f"over the stay lengths seen), so the estimator is off{mortality}."
            )
    return warnings


def _selection_warnings(physician: RunPhysician) -> list[str]:
    """A k chosen at the top of its grid may not be the best: the likelihood could still be rising."""
    selection = physician.selection
    if (
        selection.chosen_by == "fixed"
        or len(selection.log_likelihood) < 2
        or selection.n_neighbors != max(selection.log_likelihood)
    ):
        return []
    return [
        f"The KNN physician's k = {selection.n_neighbors} is the largest of the grid tried; the validation "
        "log-likelihood may rise further with a larger k (`[evaluate.behaviour] n_neighbors_grid`)."
    ]


def _physician_row(
    terms: OffPolicyTerms, config: EvaluateConfig, mortality_data: dict[str, Any], resamples: dict[str, int]
) -> ReportRow:
    """The physician's value: the observed mean discounted return (every ratio 1, ESS = stays)."""
    clip = REWARD_BOUND if config.clip_stays else None
    value = bootstrap(lambda counts: observed_value(terms, counts, clip=clip), **resamples)
    mortality = bootstrap(
        lambda counts: estimated_mortality(
            values=observed_value(terms, counts, clip=clip), counts=counts, **mortality_data
        ),
        **resamples,
    )
    n = float(terms.n_patients)
    summary = EstimateSummary(value.estimate, None, [value.low, value.high], value.lower_bound, 1.0 / n, n)
    return ReportRow(
        policy="physician",
        folders=[],
        headline=summary,
        estimators={"observed": summary},
        estimated_mortality=mortality.estimate,
        estimated_mortality_interval=[mortality.low, mortality.high],
        observed_mortality=float(mortality_data["died"].mean()),
    )


def _group_row(
    group: str,
    evaluations: list[PolicyEvaluation],
    members: list[Path],
    config: EvaluateConfig,
    mortality_data: dict[str, Any],
    resamples: dict[str, int],
    paper: list[float],
    feasible: tuple[float, float],
) -> ReportRow:
    """One policy over its seeds, for every estimator: mean +- sd of the estimate, bootstrap interval
    and 5th percentile of the seed-mean (widened by the Q-model's error where FQE was refitted),
    the largest normalised weight and the ESS (mean over seeds)."""
    clip = REWARD_BOUND if config.clip_stays else None
    terms = [evaluation.terms for evaluation in evaluations]
    # refit r of every seed's Q-model, side by side: the seed-mean under refit r
    refits = list(zip(*(evaluation.refit_terms for evaluation in evaluations)))

    def seed_mean(name: str, counts: np.ndarray | None = None, fitted: tuple[OffPolicyTerms, ...] = ()):
        return np.mean([ESTIMATORS[name](term, counts, clip=clip) for term in fitted or terms], axis=0)

    def with_refits(name: str, result: BootstrapResult, to_value=lambda value: value) -> BootstrapResult:
        if name not in MODEL_ESTIMATORS or not refits:
            return result
        return with_model_error(result, [to_value(seed_mean(name, fitted=fitted))[0] for fitted in refits])

    estimators = {}
    for name in config.estimators:
        per_seed = np.array([ESTIMATORS[name](term, clip=clip)[0] for term in terms])
        interval = with_refits(name, bootstrap(lambda counts: seed_mean(name, counts), **resamples))
        weights = [estimator_weights(name, term) for term in terms]
        estimators[name] = EstimateSummary(
            value=float(per_seed.mean()),
            value_sd=float(per_seed.std(ddof=1)) if len(members) > 1 else 0.0,
            per_seed=per_seed.tolist(),
            interval=[interval.low, interval.high],
            lower_bound=interval.lower_bound,
            max_weight=float(np.mean([w.max() for w in weights])),
            ess=float(np.mean([effective_sample_size(w) for w in weights])),
            outside_feasible_range=is_outside(float(per_seed.mean()), feasible),
        )
    headline = config.headline_estimator
    mortality = with_refits(
        headline,
        bootstrap(
            lambda counts: estimated_mortality(
                values=seed_mean(headline, counts), counts=counts, **mortality_data
            ),
            **resamples,
        ),
        lambda value: estimated_mortality(values=value, **mortality_data),
    )
    return ReportRow(
        policy=group,
        folders=[str(folder) for folder in members],
        headline=estimators[headline],
        estimators=estimators,
        estimated_mortality=mortality.estimate,
        estimated_mortality_interval=[mortality.low, mortality.high],
        small_ess=is_small_ess(estimators[headline].ess, terms[0].n_patients, config.small_ess_fraction),
        paper_wdr=paper if config.protocol == "paper" else None,
    )


def paper_protocol(
    run: RunFolder,
    policies: dict[Path, Policy],
    physician: RunPhysician,
    train: LoggedSteps,
    test: LoggedSteps,
    state_columns: list[str],
    device: str,
) -> dict[Path, float]:
    """The paper's number per policy folder (sepsis_rl.evaluation.paper_protocol), on the test table
    that holds the reward each policy was trained on (its training.json's reward_column), pi_b from
    the run's cached KNN counts. Policies without a Q-function are left out."""
    if PAPER_N_NEIGHBORS > len(train.actions):
        raise UserInputError(
            f"--protocol paper: the paper's KNN counts k = {PAPER_N_NEIGHBORS} neighbours, "
            f"more than the {len(train.actions)} training states"
        )
    counts = physician.counts("test", test, PAPER_N_NEIGHBORS)[np.arange(len(test.actions)), test.actions]
    pi_b = paper_behaviour(counts)
    steps_by_column: dict[str, LoggedSteps] = {}  # one read per reward column, shared by its policies
    values = {}
    for folder, policy in policies.items():
        if policy.q_values(logged_inputs(policy, test)[:1]) is None:
            continue
        column = _trained_reward_column(folder)
        if column not in steps_by_column:
            table = read_trajectories(_reward_table(run, column, folder), [column])
            require_state_columns([table], state_columns, "the test split")
            steps_by_column[column] = logged_steps(table, column)
            if not np.array_equal(steps_by_column[column].actions, test.actions):
                raise UserInputError(
                    f"--protocol paper: {table.source} does not hold the rows of the test split"
                )
        values[folder] = paper_wdr(policy, train, steps_by_column[column], pi_b, device)
    return values


def _add_diagnostics(
    rows: list[ReportRow],
    policies: dict[Path, Policy],
    run: RunFolder,
    test: LoggedSteps,
    pi_b_all: np.ndarray,
) -> None:
    """Why a policy ranks where it does (sepsis_rl.evaluation.diagnostics), the mean over its seeds; Q
    against the logged returns of the reward it was trained on, where a test table holds that reward."""
    for row in rows[1:]:
        found = []
        for folder in map(Path, row.folders):
            training = folder / "training.json"
            column = json.loads(training.read_text()).get("reward_column") if training.is_file() else None
            path = run.table_with_column("test", column) if column else None
            returns = (
                test.layout.returns_to_go(read_trajectories(path, [column]).values(column), GAMMA)
                if path is not None
                else np.full(len(test.actions), np.nan)
            )
            policy = policies[folder]
            found.append(
                diagnose(policy, logged_inputs(policy, test), test.actions, returns, pi_b_all).to_dict()
            )
        row.diagnostics = {
            name: (
                float(np.mean([values[name] for values in found]))
                if all(values[name] is not None for values in found)
                else None
            )
            for name in found[0]
        }


def _trained_reward_column(folder: Path) -> str:
    training = folder / "training.json"
    column = json.loads(training.read_text()).get("reward_column") if training.is_file() else None
    if column is None:
        raise UserInputError(
            f"--protocol paper: {training} does not name the reward the policy was trained on "
            "(reward_column); train it with `sepsis-rl train-policy`"
        )
    return column


def _reward_table(run: RunFolder, column: str, folder: Path) -> Path:
    """The test table that holds `column`: the relabelled one for a learned reward, else data/test."""
    table = run.table_with_column("test", column)
    if table is not None:
        return table
    raise UserInputError(
        f"--protocol paper: no test table has column {column} (the reward {folder.name} was "
        f"trained on); run `sepsis-rl relabel --run {run.root}` first"
    )


def _trust(config: EvaluateConfig, form: PolicyForm) -> dict[str, Any]:
    """The headline estimator's measured accuracy on the worlds with a known truth (ope_accuracy.py)."""
    headline = config.headline_estimator
    refitted = config.refits >= 2 and headline in MODEL_ESTIMATORS
    label = headline.upper() + (" + FQE refits" if refitted else "")
    accuracy = measured(f"{headline}_refit" if refitted else headline, form.describe())
    return {"estimator": label, "worlds": accuracy, "line": trust_line(label, form.describe(), accuracy)}


def _headline(rows: list[ReportRow], report: dict[str, Any]) -> str:
    """One line: each policy's verdict against the physicians (sepsis_rl/evaluation/verdict.py), the
    ones it can tell ranked by value, and what would help where it cannot."""
    physician, policies = rows[0], rows[1:]
    estimator = report["estimator"].upper()
    if not policies:
        return (
            f"Physician (observed): {physician.value:.2f} [{physician.interval[0]:.2f}, "
            f"{physician.interval[1]:.2f}]; no policy evaluated."
        )
    low, high = physician.interval
    decided = [row for row in policies if row.verdict.comparison != "cannot tell"]
    undecided = [f"{row.policy} ({row.verdict.reason})" for row in policies if row not in decided]
    parts = []
    if decided:
        ranked = sorted(decided, key=lambda row: -row.value)
        parts.append(
            ", ".join(
                f"{row.policy} {row.verdict.comparison} than the physicians "
                f"({row.value:.2f} [{row.interval[0]:.2f}, {row.interval[1]:.2f}])"
                for row in ranked
            )
        )
    if undecided:
        parts.append("cannot tell for " + ", ".join(undecided))
    line = (
        f"{estimator} of the {report['form']} form vs the physicians' {physician.value:.2f} "
        f"[{low:.2f}, {high:.2f}]: " + "; ".join(parts) + "."
    )
    if not decided:
        line = "Cannot tell: " + line
    failed = [rule for rule in get_args(Rule) if any(row.verdict.rule == rule for row in policies)]
    if failed:
        line += " What would help: " + "; ".join(WHAT_WOULD_HELP[rule] for rule in failed) + "."
    return line


def resolve_policy_folders(specs: list[str], run: RunFolder) -> list[Path]:
    """Each spec is a folder, a name under DIR/policies, or a glob of either; order kept, no repeats."""
    folders: list[Path] = []
    for spec in specs:
        if glob.has_magic(spec):
            matches = sorted(Path(path) for path in glob.glob(str(run.policies / spec))) or sorted(
                Path(path) for path in glob.glob(spec)
            )
            matches = [path for path in matches if path.is_dir()]
        else:
            matches = [path for path in (Path(spec), run.policies / spec) if path.is_dir()][:1]
        if not matches:
            raise UserInputError(
                f"--policy {spec}: no policy folder {spec} or {run.policies / spec}; "
                f"run `sepsis-rl train-policy --run {run.root}` first"
            )
        folders += [path for path in matches if path not in folders]
    return folders


def _check_state_columns(folder: Path, state_columns: list[str], test_path: Path) -> None:
    """A policy reads states by position: it must have been trained on the same columns in the same order."""
    training = folder / "training.json"
    trained_on = json.loads(training.read_text()).get("state_columns") if training.is_file() else None
    if trained_on is not None and trained_on != state_columns:
        raise UserInputError(f"--policy {folder}: trained on state columns other than those of {test_path}")


def group_by_seed(folders: list[Path]) -> dict[str, list[Path]]:
    """`d3qn-ec-preference-s0`, `...-s1` -> one group `d3qn-ec-preference`; other names stand alone."""
    groups: dict[str, list[Path]] = {}
    for folder in folders:
        match = SEED_SUFFIX.fullmatch(folder.name)
        groups.setdefault(match["group"] if match else folder.name, []).append(folder)
    return groups


def _evaluate_folder(
    folder: Path,
    policy: Policy,
    config: EvaluateConfig,
    train: LoggedSteps,
    test: LoggedSteps,
    pi_b: np.ndarray,
    fits: list[ModelTerms | None],
    behaviour_test: np.ndarray | None,
) -> PolicyEvaluation:
    """One policy folder in the configured form; `fits`: FQE's terms of its fit and refits ([None]
    unless the Q-model is FQE)."""
    if config.wdr and config.q_model == "own" and policy.q_values(logged_inputs(policy, test)[:1]) is None:
        raise UserInputError(f"--q-model own: {folder} has no Q-function; use --q-model fqe")
    q_model = config.q_model if config.wdr else "none"
    return evaluate_policy(
        EvaluationInput(
            policy,
            train,
            test,
            pi_b,
            form=config.form,
            q_model=q_model,
            behaviour_test=behaviour_test,
            model=fits[0],
            refits=fits[1:],
        )
    )


def _stay_outcome(frame: pd.DataFrame, layout: StepLayout) -> np.ndarray:
    """`died` on each stay's last row, one per stay in layout order."""
    return frame["died"].to_numpy(dtype=bool)[np.cumsum(layout.lengths) - 1]


def _ground_truth_source(run: RunFolder) -> CohortTransform | IcuSepsisTruth:
    """What knows the truth of the run's data: ICU-Sepsis's MDP where preprocess logged stays on
    it, else the simulator, read through the run's fitted transform (after checking that the data
    came from the simulator)."""
    manifest = json.loads(run.require(run.manifest, "preprocess").read_text())
    preprocess = [entry for entry in manifest["stages"] if entry["stage"] == "preprocess"]
    if not preprocess:
        raise UserInputError(f"--ground-truth: {run.manifest} records no preprocess stage")
    if preprocess[-1]["config"].get("source") == "icu-sepsis":
        return IcuSepsisTruth.of_preprocess(preprocess[-1]["config"])
    source = preprocess[-1]["config"].get("input")
    if source is not None:
        raise UserInputError(
            f"--ground-truth: the data of {run.root} came from {source}, not the simulator; "
            "true mortality is known only for a simulated cohort"
        )
    return CohortTransform.from_dict(json.loads(run.require(run.transform, "preprocess").read_text()))


def _add_ground_truth(
    rows: list[ReportRow],
    policies: dict[Path, Policy],
    config: EvaluateConfig,
    transform: CohortTransform | IcuSepsisTruth,
    physician: RunPhysician,
    quiet: bool,
) -> dict[str, Any]:
    """True mortality by closed-loop rollout: the same simulated patients and action draws (one
    seed) for every policy and form. Each policy row gets its greedy form's truth and the evaluated
    form's (one rollout where the form is greedy); the mixture's pi_b is the run's KNN on the
    simulator's states. Returns the KNN physician model's own truth, sampling its action shares."""
    if isinstance(transform, IcuSepsisTruth):
        return transform.add_ground_truth(rows, policies, config, physician)
    form = config.form
    knn = physician.policy

    def truth(policy: Policy | str, title: str, distribution=None) -> GroundTruth:
        with progress_bar(f"rollout {title}", total=config.ground_truth_patients, quiet=quiet) as progress:
            result = rollout(
                policy,
                config.ground_truth_patients,
                config.seed,
                transform,
                GAMMA,
                progress,
                action_distribution=distribution,
            )
        return GroundTruth(result.mortality, list(result.mortality_ci), result.mean_return)

    for row in rows:
        if row.is_physician:
            row.truth = row.greedy_truth = truth("physician", "simulated physicians")
            continue
        members = [policies[Path(folder)] for folder in row.folders]
        greedy = [truth(policy, f"{row.policy} greedy") for policy in members]
        row.greedy_truth = _seed_mean(greedy)
        row.truth = (
            _seed_mean(
                [
                    truth(
                        policy,
                        f"{row.policy} {form.name}",
                        form.action_distribution(policy, knn.action_probabilities),
                    )
                    for policy in members
                ]
            )
            if form.stochastic
            else row.greedy_truth
        )
    model = truth(knn, "KNN physician model", knn.action_probabilities)
    return {
        "policy": PHYSICIAN_MODEL,
        "n_neighbors": physician.n_neighbors,
        "true_mortality": model.mortality,
        "true_mortality_ci": model.mortality_ci,
        "true_return": model.mean_return,
    }


@dataclass(frozen=True)
class IcuSepsisTruth:
    """The exact truth of a run logged on ICU-Sepsis: each policy's survival and discounted return
    on the MDP by dynamic programming, a policy acting on observations first made a per-state
    action distribution (averaged over noisy observations of each state where preprocess added
    noise). No sampling, so every interval is the point itself; except for a policy with history,
    whose outcome is sampled on the MDP (`sampled_outcome`, a Wilson interval)."""

    mdp: IcuSepsisMDP
    observation_noise: float
    hand_reward: HandRewardConfig

    @classmethod
    def of_preprocess(cls, preprocess: dict[str, Any]) -> IcuSepsisTruth:
        return cls(
            load_icu_sepsis(),
            float(preprocess["observation_noise"]),
            HandRewardConfig.model_validate(preprocess["hand_reward"]),
        )

    def add_ground_truth(
        self,
        rows: list[ReportRow],
        policies: dict[Path, Policy],
        config: EvaluateConfig,
        physician: RunPhysician,
    ) -> dict[str, Any]:
        """`_add_ground_truth` on the MDP: the physician row is the MDP's physicians' policy; the
        returned KNN model's entry carries the references (physicians', random, optimal)."""
        mdp = self.mdp
        rewards = (
            mdp.hand_rewards(self.hand_reward)
            if config.eval_reward == "hand"
            else mdp.outcome_rewards(self.hand_reward.terminal)
        )
        knn = physician.policy

        def truth(per_state: np.ndarray) -> GroundTruth:
            return ground_truth(true_outcome(mdp, per_state, rewards, GAMMA))

        def ground_truth(outcome: TrueOutcome) -> GroundTruth:
            return GroundTruth(outcome.mortality, list(outcome.mortality_ci), outcome.mean_return)

        def acting(probabilities: Callable[[np.ndarray], np.ndarray], steps: int = 0) -> GroundTruth:
            outcome = policy_outcome(
                mdp,
                probabilities,
                steps,
                self.observation_noise,
                config.ground_truth_patients,
                config.seed,
                rewards,
                GAMMA,
            )
            return ground_truth(outcome)

        def form_truth(policy: Policy, form: PolicyForm) -> GroundTruth:
            return acting(FormDistribution(form, policy, knn.action_probabilities), history_steps(policy))

        references = reference_policies(mdp, rewards, GAMMA)
        for row in rows:
            if row.is_physician:
                row.truth = row.greedy_truth = truth(references["physician"])
                continue
            members = [policies[Path(folder)] for folder in row.folders]
            row.greedy_truth = _seed_mean([form_truth(policy, PolicyForm("greedy")) for policy in members])
            row.truth = (
                _seed_mean([form_truth(policy, config.form) for policy in members])
                if config.form.stochastic
                else row.greedy_truth
            )
        model = acting(knn.action_probabilities)
        return {
            "policy": PHYSICIAN_MODEL,
            "n_neighbors": physician.n_neighbors,
            "true_mortality": model.mortality,
            "true_mortality_ci": model.mortality_ci,
            "true_return": model.mean_return,
            "ground_truth": "ICU-Sepsis MDP, dynamic programming",
            "references": {
                name: {"true_mortality": reference.mortality, "true_return": reference.mean_return}
                for name, reference in ((name, truth(policy)) for name, policy in references.items())
            },
        }


def _seed_mean(truths: list[GroundTruth]) -> GroundTruth:
    """A row's truth over its seeds: the mean mortality, interval ends and return."""
    return GroundTruth(
        mortality=float(np.mean([truth.mortality for truth in truths])),
        mortality_ci=[float(np.mean([truth.mortality_ci[end] for truth in truths])) for end in (0, 1)],
        mean_return=float(np.mean([truth.mean_return for truth in truths])),
    )


def _write_figures(
    out: Path,
    rows: list[ReportRow],
    test: LoggedSteps,
    evaluations: dict[Path, PolicyEvaluation],
    groups: dict[str, list[Path]],
    curve: MortalityCurve,
    mortality_of: Callable[[float], float],
    physician: RunPhysician,
    run: RunFolder,
    config: EvaluateConfig,
) -> list[Path]:
    """Action bar chart and heatmaps (a group's counts are the mean over its seeds), the mortality
    curve with the report's own map, and the reliability of the KNN physician on val."""
    counts = {"physician": action_counts(test.actions)}
    for group, members in groups.items():
        counts[group] = np.mean(
            [action_counts(evaluations[folder].greedy_action) for folder in members], axis=0
        )
    values = {row.policy: row.value for row in rows}
    selection = physician.selection
    heatmaps = action_heatmaps(
        counts,
        *dose_ranges(run),
        counted="test steps (a policy group: mean over its seeds)",
        title="The physicians' logged actions and each policy's greedy action on the test steps "
        f"(evaluated: the {config.form.describe()} form)",
    )
    impossible = [row.policy for row in rows if row.headline.outside_feasible_range]
    mortality = mortality_curve_plot(curve, config.mortality_map, mortality_of, values, impossible)
    return [
        save_figure(out / "figures" / "actions.png", action_bar_chart(counts)),
        save_figure(out / "figures" / "action_heatmaps.png", heatmaps),
        save_figure(out / "figures" / "mortality.png", mortality),
        save_figure(
            out / "figures" / "behaviour_reliability.png",
            reliability_plot(selection.calibration, f"KNN physician, k = {selection.n_neighbors} (val)"),
        ),
    ]


def dose_ranges(run: RunFolder) -> tuple[list[str], list[str]]:
    """Each IV-fluid and vasopressor bin's dose range from the run's transform; the bin numbers for
    a run whose tables were made by hand (no DIR/data/transform.json)."""
    if not run.transform.is_file():
        bins = [f"bin {index}" for index in range(N_BINS)]
        return bins, bins
    transform = CohortTransform.from_dict(json.loads(run.transform.read_text()))
    return IV_FLUID.bin_ranges(transform.iv_bin_edges), VASOPRESSOR.bin_ranges(transform.vaso_bin_edges)


def _steps_table(
    frame: pd.DataFrame, test: LoggedSteps, pi_b: np.ndarray, evaluations: dict[Path, PolicyEvaluation]
) -> pd.DataFrame:
    """One row per test step and policy folder: every term behind the estimate, to audit or recompute."""
    columns = [
        "policy",
        "icustayid",
        "step",
        "action",
        "reward",
        "pi_b",
        "pi_e",
        "q_hat",
        "v_hat",
        "greedy_action",
    ]
    tables = [
        pd.DataFrame(
            {
                "policy": folder.name,
                "icustayid": frame["icustayid"].to_numpy(),
                "step": frame["step"].to_numpy(),
                "action": test.actions,
                "reward": test.rewards,
                "pi_b": pi_b,
                "pi_e": evaluation.pi_e,
                "q_hat": evaluation.q_hat,
                "v_hat": evaluation.v_hat,
                "greedy_action": evaluation.greedy_action,
            }
        )
        for folder, evaluation in evaluations.items()
    ]
    return pd.concat(tables, ignore_index=True) if tables else pd.DataFrame(columns=columns)


def finite_or_none(value: Any) -> Any:
    """JSON has no NaN: an undefined number (e.g. an ESS of no consistent trajectory) becomes null."""
    if isinstance(value, dict):
        return {key: finite_or_none(item) for key, item in value.items()}
    if isinstance(value, list):
        return [finite_or_none(item) for item in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if np.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def _truth_cell(truth: GroundTruth | None) -> str:
    return "n/a" if truth is None else f"{percent(truth.mortality)} {_interval(truth.mortality_ci, percent)}"


def _interval(bounds: list[float | None], show=number) -> str:
    return f"[{show(bounds[0])}, {show(bounds[1])}]"


def _spread(row: ReportRow) -> str:
    """` +- sd` over seeds where there are several."""
    return f" +- {number(row.headline.value_sd)}" if row.seeds > 1 else ""


def _impossible(summary: EstimateSummary) -> str:
    """The mark of a value outside the returns the data allows (the warnings say more)."""
    return " (impossible)" if summary.outside_feasible_range else ""


def _summary_line(row: ReportRow, estimator: str) -> str:
    label = "observed" if row.is_physician else estimator
    text = (
        f"{label} {number(row.value)}{_spread(row)}{_impossible(row.headline)} {_interval(row.interval)}, "
        f"est. mortality {percent(row.estimated_mortality)}"
    )
    if row.greedy_truth is not None and not row.is_physician:
        text += f", true {percent(row.greedy_truth.mortality)} greedy"
        if row.truth is not row.greedy_truth:
            text += f" ({percent(row.truth.mortality)} as evaluated)"
    elif row.truth is not None:
        text += f", true {percent(row.truth.mortality)}"
    return text + (", ESS small" if row.small_ess else "")


def _markdown(report: dict[str, Any], rows: list[ReportRow]) -> str:
    estimator = report["estimator"].upper()
    truth = any(row.truth is not None for row in rows)
    paper = report["protocol"] == "paper"
    behaviour = report["behaviour"]
    header = [
        "policy",
        "seeds",
        f"{estimator} (mean +- sd over seeds)",
        "95% interval",
        "lower bound (5th pct)",
        "ESS",
        "largest weight",
        f"est. mortality ({report['mortality_map']})",
    ]
    header += ["paper's WDR"] if paper else []
    stochastic = report["policy_form"] != "greedy"
    if truth:  # the greedy form's first: the policy that would be deployed
        header += ["true mortality, greedy (95% interval)"]
        header += [f"true mortality, {report['form']}"] if stochastic else []
        header += ["est. - true"]
    clip = f", each stay clipped to +-{report['clip_stays']:g}" if report["clip_stays"] else ""
    lines = [
        f"# Evaluation: {Path(report['run']).name} / {report['eval_reward']}",
        "",
        f"**Headline.** {report['headline']}",
        "",
        f"**How far to trust it.** {report['trust']['line']}",
        "",
        f"{estimator} of the **{report['form']}** form of each policy on the test split ({report['test_stays']} "
        f"stays, {report['test_steps']} steps), reward `{report['eval_reward']}`, gamma {report['gamma']}, "
        f"Q-model {report['q_model']}{clip}; KNN physician k = {behaviour['n_neighbors']} "
        f"({behaviour['chosen_by']}, floor {behaviour['probability_floor']}); {report['bootstrap']} "
        "patient-level bootstrap resamples; the physician's value is the observed mean discounted return. "
        f"'Cannot tell' with fewer than {report['min_test_stays']} test stays, below an ESS of "
        f"{report['small_ess']:g} stays, for an estimate outside the returns possible on this data "
        f"{_interval(report['feasible_return_range'])} (marked 'impossible'), or where the 95% interval "
        "touches or overlaps the physician's.",
        "",
    ]
    warnings = [f"- {warning}" for warning in report["warnings"]]
    table = []
    for row in rows:
        cells = [
            row.policy,
            str(row.seeds or "-"),
            f"{number(row.value)}{_spread(row)}{_impossible(row.headline)}",
            _interval(row.interval),
            number(row.headline.lower_bound),
            number(row.ess, 1),
            number(row.headline.max_weight, 3),
            f"{percent(row.estimated_mortality)} {_interval(row.estimated_mortality_interval, percent)}"
            + (" (read at an impossible value)" if row.headline.outside_feasible_range else ""),
        ]
        if paper:
            cells.append("-" if row.is_physician else number(row.paper_value))
        if truth:
            cells.append(_truth_cell(row.greedy_truth))
            cells += [_truth_cell(row.truth)] if stochastic else []
            cells.append(
                percent(None if row.truth is None else row.estimated_mortality - row.truth.mortality)
            )
        table.append(cells)
        if row.small_ess:
            warnings.append(
                f"- **{row.policy}**: effective sample size {number(row.ess, 1)} of "
                f"{report['test_stays']} stays; the estimate rests on few trajectories."
            )
    model = report.get("physician_model")
    if model is not None:  # truth only: no estimate is of this policy
        cells = [f"{model['policy']}, k = {model['n_neighbors']}"] + ["-"] * (len(header) - 1)
        shown = f"{percent(model['true_mortality'])} {_interval(model['true_mortality_ci'], percent)}"
        for column, name in enumerate(header):  # its own truth in the greedy and the form's column
            if name.startswith("true mortality"):
                cells[column] = shown
        table.append(cells)
    lines.append(markdown_table(header, table))
    if model is not None and "references" in model:
        shown = ", ".join(
            f"{name} {percent(truth['true_mortality'])} (return {number(truth['true_return'])})"
            for name, truth in model["references"].items()
        )
        lines += [
            "",
            "True mortality and return exact, on ICU-Sepsis's MDP by dynamic programming (no sampling, "
            "so each interval is the point): a policy acting on observations is first made a per-state "
            "action distribution, averaged over noisy observations of each state where preprocess added "
            "noise; a policy with history (no per-state distribution) is instead run on "
            "ground-truth-patients stays sampled from the MDP (a 95% Wilson interval). `physician` is the MDP's physicians' policy; `{model['policy']}` the KNN model of "
            f"them that every ratio divides by. References, true mortality: {shown} (optimal: policy "
            "iteration on the evaluation reward, told the true states).",
        ]
    elif model is not None:
        lines += [
            "",
            "True mortality by closed-loop rollout on new simulated patients: `physician` is the "
            f"simulated physicians; `{model['policy']}` is the KNN model of them that every ratio "
            "divides by (and the mixture mixes in), sampling its own action shares.",
        ]
    if rows[0].observed_mortality is not None:
        lines += ["", f"Observed test mortality: {percent(rows[0].observed_mortality)}."]
    if paper:
        lines += [
            "",
            "The paper's WDR (its public code, Sepsisrl/Ours.py): the policy's own Q and softmax(Q) as "
            "pi_e, on the learned reward it was trained on, pi_b the shares of k = 300 neighbours (0 read as "
            "0.001), each stay clipped to [-15, 15]: a number on the policy's own reward scale, not an "
            "estimate of the outcome value in the other columns.",
        ]
    lines += [
        "",
        "## Every estimator",
        "",
        markdown_table(
            [
                "policy",
                "estimator",
                "value",
                "95% interval",
                "lower bound (5th pct)",
                "ESS",
                "largest weight",
            ],
            (
                [
                    row.policy,
                    name,
                    f"{number(summary.value)}{_impossible(summary)}",
                    _interval(summary.interval),
                ]
                + [number(summary.lower_bound), number(summary.ess, 1), number(summary.max_weight, 3)]
                for row in rows
                for name, summary in row.estimators.items()
            ),
        ),
    ]
    lines += [
        "",
        "## Why: support, optimism, distance to the physicians",
        "",
        "On the test split (mean over seeds): `unsupported` = share of states whose greedy action the "
        "physicians take with probability < 0.01 there (KNN); `pi_b(greedy)` = their mean probability of "
        "it; `max-Q` / `logged Q` / `G` = the policy's Q of its greedy action, of the logged action, and the "
        "logged stays' realised discounted return on the reward it was trained on; `TV` = total variation "
        "between its greedy actions and the logged ones; `agree` = share of states where they are equal. "
        "A high unsupported share with max-Q far above G is the signature of extrapolation.",
        "",
        markdown_table(
            ["policy", "unsupported", "pi_b(greedy)", "max-Q", "logged Q", "G", "TV", "agree"],
            (
                [row.policy, percent(row.diagnostics["unsupported_share"])]
                + [number(row.diagnostics["physician_probability"])]
                + [
                    number(row.diagnostics[key], 1)
                    for key in ("mean_greedy_q", "mean_logged_q", "mean_return")
                ]
                + [number(row.diagnostics["action_tv"]), number(row.diagnostics["agreement"])]
                for row in rows[1:]
            ),
            align="l" + "r" * 7,
        ),
    ]
    likelihood = behaviour["val_log_likelihood"]
    lines += [
        "",
        "## Physician policy (KNN)",
        "",
        f"k = {behaviour['n_neighbors']} ({behaviour['chosen_by']}); mean log-likelihood of the logged "
        "validation actions per k:",
        "",
        markdown_table(
            ["k", *likelihood], [["val log-likelihood", *(number(value, 3) for value in likelihood.values())]]
        ),
        "",
        "Calibration on val (every state and action; predicted pi_b against how often it was the logged "
        f"action): expected calibration error {number(behaviour['calibration']['expected_calibration_error'], 4)}"
        ", figure `figures/behaviour_reliability.png`.",
    ]
    if warnings:
        lines += ["", "## Warnings", *warnings]
    lines += [
        "",
        "## Figures",
        *(f"![{Path(path).stem}]({path})" for path in report["figures"]),
        "",
        f"Every weight and model term behind the estimates: `{report['steps']}`.",
        "",
    ]
    return "\n".join(lines)
