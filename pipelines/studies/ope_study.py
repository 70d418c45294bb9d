"""Regenerate reports/ope.md and reports/figures/ope_*.png: which off-policy estimator and policy
form track the true value across a zoo of policies on the simulator (and, on a policy-quality run
of ICU-Sepsis, the same on its MDP: reports/icu_sepsis/).

    sepsis-rl study ope [--config FILE.toml] [--run runs/policy-quality] [--out reports] [--only GLOB]

The zoo is policy folders of a finished `sepsis-rl study policy-quality` run (globs under DIR/policies:
seed 0 of every variant, training checkpoints) and reference policies (the run's KNN physician
policy, `ObservationRule`). For every member and form (greedy, softmax(Q / T), or the mixture with
the physicians) it computes, on the test split against the run's cached KNN pi_b: every estimator
of `sepsis_rl.evaluation.estimators` with Q-hat by FQE of that form, a 95% patient-bootstrap
interval and the 5th-percentile lower bound; for the forms given `fqe_refits`, the model-based
estimators' intervals with the model's error too (`bootstrap.with_model_error`, from FQE refitted on
resamples of the training stays); for the greedy form also the paper's protocol
(`sepsis_rl.evaluation.paper_protocol`: own Q, softmax(Q), the learned reward, each stay clipped); and the truth
of the same form in the run's world (`pipelines.studies.worlds`): a closed-loop rollout on new
simulated patients, or exact on ICU-Sepsis's MDP (sampled for a policy with history; there the
zoo's references are the KNN physician alone: `ObservationRule` reads the simulator's raw
vitals). DIR/quality/*.json holds no
rollout return (its `mean_return` is the logged return of the diagnostics), so the greedy truth
is rolled out again, and its mortality is checked against that file's. Then, per estimator and
form: Spearman's rank correlation with the true value, the regret of deploying the top-estimated
policy, the mean absolute error, the interval's coverage of the truth and the median ESS.

Resumable: each (member, form) result goes to DIR/ope_study/<member>--<form>.json with the settings
it was made with (its refits' estimates to <member>--<form>--refits.json), and a rerun skips every
result whose settings are unchanged; the FQE fits themselves are cached in the run folder
(pipelines/run/fqe_cache.py), shared with an `evaluate` that runs with the same torch thread count. `--only GLOB`
computes just the members whose name matches (no report), so several processes share the members;
run once with `--only none` first, so that the KNN counts are searched and cached by one process.
"""

from __future__ import annotations

import fnmatch
import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd
import pydantic
import torch

from pipelines.run.artifacts import (
    RunFolder,
    file_sha256,
    save_figure,
    write_json,
    write_table,
    write_text,
)
from pipelines.run.behaviour_cache import RunPhysician, fit_run_physician
from pipelines.run.fqe_cache import FQERequest, RunFQE, folder_identity
from pipelines.run.ope_accuracy import MAX_REGRET, MEASURED, MIN_COVERAGE, MIN_SPEARMAN, TABLE, write_metrics
from pipelines.run.progress import progress_bar
from pipelines.stages.config import EvaluateConfig
from pipelines.stages.evaluate import SEED_SUFFIX, finite_or_none, paper_protocol
from pipelines.studies.resumable import commit_data, committed_data, made_by, settings_key, stored_if_current
from pipelines.studies.worlds import IcuSepsisWorld, SimulatorWorld, world_of
from sepsis_rl.cohort.simulator import Z_95
from sepsis_rl.config import StrictConfig
from sepsis_rl.data.table import read_trajectories, require_state_columns
from sepsis_rl.data.views import LoggedSteps, logged_steps
from sepsis_rl.errors import ParameterError
from sepsis_rl.evaluation.bootstrap import BootstrapResult, bootstrap, with_model_error
from sepsis_rl.evaluation.config import MODEL_ESTIMATORS, FQEConfig, KNNBehaviourConfig
from sepsis_rl.evaluation.estimators import (
    ESTIMATORS,
    GAMMA,
    REWARD_BOUND,
    OffPolicyTerms,
    effective_sample_size,
    estimator_weights,
)
from sepsis_rl.evaluation.forms import PolicyForm
from sepsis_rl.evaluation.off_policy import EvaluationInput, evaluate_policy, logged_terms
from sepsis_rl.evaluation.ranking import coverage, regret_points, spearman, spearman_interval
from sepsis_rl.markdown import markdown_table, number, percent
from sepsis_rl.policy.base import Policy, logged_inputs
from sepsis_rl.policy.reference import ObservationRule
from sepsis_rl.policy.registry import load_policy
from sepsis_rl.runtime import resolve_device, seed_everything

EVAL_REWARD = "reward_terminal"  # the real outcome reward; the rollout's mean_return is its value
# every row of the metric table: the estimators, WDR with each stay clipped to [-15, 15], WDR's
# bootstrap lower bound, and the paper's protocol
LABELS = {
    "wis": "WIS",
    "per_horizon_wis": "per-horizon WIS",
    "wdr": "WDR",
    "dr": "DR",
    "dm": "DM",
    "wdr_clipped": "WDR clipped",
    "wdr_lower_bound": "WDR lower bound",
    "paper": "paper protocol",
    "wdr_refit": "WDR + FQE refits",
    "dr_refit": "DR + FQE refits",
    "dm_refit": "DM + FQE refits",
}
BOOTSTRAPPED = {**{name: (name, None) for name in ESTIMATORS}, "wdr_clipped": ("wdr", REWARD_BOUND)}
# the estimators whose interval gets the model's error from FQE refits: the same estimate, wider interval
REFITTED = {f"{name}_refit": name for name in MODEL_ESTIMATORS}
# what a deployment decision can rest on: an estimate of the value with a two-sided interval
RECOMMENDABLE = (*BOOTSTRAPPED, *REFITTED)
Reference = Literal["physician", "observation-rule"]
REFERENCE_NAMES = {"physician": "physician-knn", "observation-rule": "observation-rule"}


class FormSetting(StrictConfig):
    """One form of every zoo member (forms.PolicyForm); the mixture's eps defaults to evaluate's."""

    name: Literal["greedy", "softmax", "mixture"] = "greedy"
    temperature: float = pydantic.Field(1.0, gt=0)  # softmax only
    mixture_eps: float = pydantic.Field(EvaluateConfig.model_fields["mixture_eps"].default, ge=0, le=1)
    fqe_refits: int = pydantic.Field(
        0,
        ge=0,
        description="FQE refits on resampled training stays, for the model-error intervals of WDR, DR and "
        "DM in this form (0: none; 2 or more; each costs one FQE fit per policy)",
    )

    @property
    def form(self) -> PolicyForm:
        return PolicyForm(self.name, self.temperature, self.mixture_eps)

    @property
    def slug(self) -> str:
        """`greedy`, `softmax-T5`, `mixture-eps0.5`: the form's part of a file name."""
        if self.name == "softmax":
            return f"softmax-T{self.temperature:g}"
        return f"mixture-eps{self.mixture_eps:g}" if self.name == "mixture" else "greedy"

    def settings(self) -> dict[str, Any]:
        """What the form's results depend on (a greedy result does not depend on T or eps)."""
        return {
            "name": self.name,
            **({"temperature": self.temperature} if self.name == "softmax" else {}),
            **({"mixture_eps": self.mixture_eps} if self.name == "mixture" else {}),
        }


class OPEStudyConfig(StrictConfig):
    policies: list[str] = [
        "*-s0"
    ]  # globs of policy folders under DIR/policies (checkpoints: `*/checkpoints/step-*`)
    exclude: list[str] = []  # globs of member names left out (e.g. the folder of a variant no longer run)
    references: list[Reference] = [
        "physician",
        "observation-rule",
    ]  # the KNN pi_b as a policy; ObservationRule
    forms: list[FormSetting] = pydantic.Field(
        default=[FormSetting(), FormSetting(name="mixture")], min_length=1
    )
    rollout_patients: int = pydantic.Field(4000, gt=1, description="new simulated patients per rollout")
    rollout_seed: int = pydantic.Field(
        1, ge=0, description="which new patients (and stochastic forms' draws)"
    )
    bootstrap: int = pydantic.Field(1000, ge=10, description="patient-level resamples per interval")
    seed: int = pydantic.Field(0, ge=0, description="bootstrap resamples and FQE initialisation")
    refit_members: list[str] = pydantic.Field(
        ["*"],
        description="globs of the member names whose forms get FQE refits (each refit is one FQE fit per "
        "member and form, so a subset bounds the study's time)",
    )
    behaviour: KNNBehaviourConfig = KNNBehaviourConfig()  # the KNN physician (k by val log-likelihood)
    fqe: FQEConfig = FQEConfig()
    device: str = "cpu"


@dataclass(frozen=True)
class Member:
    """One policy of the zoo: a trained folder (final or checkpoint) or a reference policy."""

    name: str  # file stem and report label
    kind: Literal["policy", "checkpoint", "reference"]
    folder: Path | None = None  # None for a reference

    def identity(self) -> dict[str, str]:
        """What its results depend on: the policy files' hashes, or the reference's name."""
        if self.folder is None:
            return {"reference": self.name}
        return {
            "folder": self.name,
            **{name: file_sha256(self.folder / name) for name in ("config.json", "weights.pt")},
        }

    def fqe_identity(self) -> dict[str, str]:
        """What its FQE fits depend on, as `evaluate` keys them, so the two share the run's cached fits."""
        return self.identity() if self.folder is None else folder_identity(self.folder)


@dataclass(frozen=True)
class StudyContext:
    """What every (member, form) reads, loaded once: the splits, the cached KNN physician and its pi_b."""

    run: RunFolder
    train: LoggedSteps
    test: LoggedSteps
    state_columns: list[str]
    physician: RunPhysician
    behaviour_test: np.ndarray  # pi_b(. | s) of every test row, [rows, 25]
    behaviour_train: np.ndarray | None  # of every train row, for the mixture's FQE (None: no mixture form)
    world: SimulatorWorld | IcuSepsisWorld  # where the truth comes from
    data: dict[str, str]  # hashes of the tables and transform every result depends on
    device: str
    fqe: RunFQE  # the run's cached FQE fits

    @property
    def pi_b(self) -> np.ndarray:
        """pi_b of each logged test action, [rows]."""
        return self.behaviour_test[np.arange(len(self.test.actions)), self.test.actions]


def run_study(
    config: OPEStudyConfig,
    run: RunFolder,
    out: Path,
    command: str,
    quiet: bool = False,
    only: str | None = None,
    data_command: str | None = None,
) -> Path | None:
    """Compute every (member, form) not cached yet and write the report; with `only`, just those
    members. The estimates and the report's context go to OUT/data/ (`render_from_data` rebuilds
    the report from them); `command` heads the report, `data_command` (what made the estimates,
    where it differs) follows it."""
    seed_everything(config.seed)
    torch.set_num_threads(1)  # FQE's network is small: more threads only contend (and far worse under load)
    context = load_context(config, run, quiet)
    members = zoo(config, run)
    selected = [member for member in members if only is None or fnmatch.fnmatch(member.name, only)]
    results = []
    with progress_bar("OPE study", total=len(selected) * len(config.forms), quiet=quiet) as progress:
        for member in selected:
            for setting in config.forms:
                result = member_result(config, context, member, setting)
                results.append({**result, "refits": refit_result(config, context, member, setting)})
                progress(len(results), member=member.name)
    if only is not None:
        return None
    table = long_table(
        results, [setting.form.describe() for setting in config.forms if setting.fqe_refits >= 2]
    )
    write_table(run.root / "ope_study" / "estimates.csv", table)
    report_context = OPEReportContext(
        world_title=context.world.title,
        exact=isinstance(context.world, IcuSepsisWorld),
        run_root=str(run.root),
        test_stays=int(context.test.layout.shape[0]),
        test_steps=len(context.test.actions),
        n_neighbors=int(context.physician.selection.n_neighbors),
        chosen_by=context.physician.selection.chosen_by,
        member_kinds={
            kind: int(count) for kind, count in pd.Series([m.kind for m in members]).value_counts().items()
        },
        truth_check=_truth_check(table, run, config),
        data_command=data_command,
    )
    stored = {"config": config.model_dump(mode="json"), **asdict(report_context)}
    commit_data(out, ESTIMATES_TABLE, table, CONTEXT_FILE, stored)
    return _write(config, report_context, table, out, command)


ESTIMATES_TABLE, CONTEXT_FILE = "ope_estimates.csv", "ope_context.json"


@dataclass(frozen=True)
class OPEReportContext:
    """What the report reads besides the estimates table, kept beside it in OUT/data/: the world,
    the run's test split and KNN physician, the zoo's kinds, the truth check, and the command that
    made the table."""

    world_title: str
    exact: bool
    run_root: str
    test_stays: int
    test_steps: int
    n_neighbors: int
    chosen_by: str
    member_kinds: dict[str, int]
    truth_check: str
    data_command: str | None = None


def render_from_data(out: Path, command: str) -> Path:
    """The report again from OUT/data/ alone (what `run_study` committed there)."""
    table_path, stored = committed_data(out, ESTIMATES_TABLE, CONTEXT_FILE)
    config = OPEStudyConfig.model_validate(stored.pop("config"))
    table = pd.read_csv(table_path)
    return _write(config, OPEReportContext(**stored), table, out, command)


def _write(
    config: OPEStudyConfig, context: OPEReportContext, table: pd.DataFrame, out: Path, command: str
) -> Path:
    metrics = metric_table(table)
    write_metrics(out, context.world_title, metrics)  # what evaluate's report reads (ope_accuracy.py)
    figures = [
        scatter_figure(
            table[table["form"] == setting.form.describe()],
            metrics,
            setting,
            out / "figures" / f"ope_{setting.slug}.png",
        )
        for setting in config.forms
    ]
    return write_text(out / "ope.md", render(config, context, table, metrics, figures, out, command))


def load_context(config: OPEStudyConfig, run: RunFolder, quiet: bool) -> StudyContext:
    """The splits on the outcome reward, the KNN physician (searched once per run and split, cached)."""
    device = str(resolve_device(config.device))
    paths = {split: run.require(run.split(split), "preprocess") for split in ("train", "val", "test")}
    world = world_of(run, config.rollout_patients, config.rollout_seed)
    if isinstance(world, IcuSepsisWorld) and "observation-rule" in config.references:
        raise ParameterError(
            "references",
            f"observation-rule reads the simulator's raw vitals; {run.root} was logged on ICU-Sepsis: "
            'use references = ["physician"]',
        )
    tables = {split: read_trajectories(path, [EVAL_REWARD]) for split, path in paths.items()}
    state_columns = tables["train"].state_columns
    require_state_columns([tables["val"], tables["test"]], state_columns, tables["train"].source)
    steps = {split: logged_steps(table, EVAL_REWARD) for split, table in tables.items()}
    physician = fit_run_physician(run, steps["train"], steps["val"], config.behaviour, device, quiet)
    mixture = any(setting.form.needs_behaviour for setting in config.forms)
    fqe = RunFQE(
        run, steps["train"], steps["test"], EVAL_REWARD, physician, config.fqe, config.seed, device, quiet
    )
    hashed = [
        run.transform,
        *paths.values(),
        run.split("test", relabelled=True),
    ]  # relabelled: the paper's reward
    return StudyContext(
        run=run,
        train=steps["train"],
        test=steps["test"],
        state_columns=state_columns,
        physician=physician,
        behaviour_test=physician.probabilities("test", steps["test"]),
        behaviour_train=physician.probabilities("train", steps["train"]) if mixture else None,
        world=world,
        data={
            str(path.relative_to(run.root)): file_sha256(path) if path.is_file() else "absent"
            for path in hashed
        },
        device=device,
        fqe=fqe,
    )


def zoo(config: OPEStudyConfig, run: RunFolder) -> list[Member]:
    """The policy folders matching the globs (sorted, no repeats) and not excluded, then the references."""
    folders = sorted(
        {
            folder
            for pattern in config.policies
            for folder in run.policies.glob(pattern)
            if (folder / "config.json").is_file()
        }
    )
    members = [
        Member(
            str(folder.relative_to(run.policies)).replace("/checkpoints/", "-"),
            "checkpoint" if folder.parent.name == "checkpoints" else "policy",
            folder,
        )
        for folder in folders
    ]
    members += [Member(REFERENCE_NAMES[name], "reference") for name in config.references]
    return [
        member for member in members if not any(fnmatch.fnmatch(member.name, glob) for glob in config.exclude)
    ]


def member_policy(member: Member, context: StudyContext) -> Policy:
    if member.folder is not None:
        return load_policy(member.folder, device=context.device)
    if member.name == REFERENCE_NAMES["physician"]:
        return context.physician.policy
    return ObservationRule(context.world.transform)


def _member_settings(
    config: OPEStudyConfig, context: StudyContext, member: Member, setting: FormSetting
) -> dict[str, Any]:
    """What a member's cached result depends on: the policy, its form, the data, pi_b and FQE."""
    return {
        "member": member.identity(),
        "form": setting.settings(),
        "data": context.data,
        "behaviour": {**config.behaviour.model_dump(), "chosen_n_neighbors": context.physician.n_neighbors},
        "fqe": config.fqe.model_dump(),
    }


def member_result(
    config: OPEStudyConfig, context: StudyContext, member: Member, setting: FormSetting
) -> dict[str, Any]:
    """Estimates and truth of one member in one form, from DIR/ope_study/ when its settings are unchanged."""
    path = context.run.root / "ope_study" / f"{member.name}--{setting.slug}.json"
    settings = {
        **_member_settings(config, context, member, setting),
        "bootstrap": config.bootstrap,
        "seed": config.seed,
        "rollout_patients": config.rollout_patients,
        "rollout_seed": config.rollout_seed,
    }
    key = settings_key(settings)
    if (stored := stored_if_current(path, key)) is not None:
        return stored["result"]
    policy, form = member_policy(member, context), setting.form
    evaluation = evaluate_policy(
        EvaluationInput(
            policy,
            context.train,
            context.test,
            context.pi_b,
            form=form,
            q_model="fqe",
            behaviour_test=context.behaviour_test,
            model=context.fqe.model_terms(
                [FQERequest(member.name, member.fqe_identity(), policy, form, range(1))]
            )[0][0],
        )
    )
    # the paper deploys the greedy policy and reports this number for it; policies without Q are left out
    paper = (
        paper_protocol(
            context.run,
            {member.folder: policy},
            context.physician,
            context.train,
            context.test,
            context.state_columns,
            context.device,
        ).get(member.folder)
        if setting.name == "greedy" and member.folder is not None
        else None
    )
    truth = context.world.form_truth(policy, form, context.physician.policy.action_probabilities)
    result = {
        "member": member.name,
        "kind": member.kind,
        "form": form.describe(),
        "truth": truth,
        "estimates": bootstrapped_estimates(evaluation.terms, config),
        "paper": paper,
    }
    write_json(path, finite_or_none({"key": key, "settings": settings, "result": result}))
    return json.loads(path.read_text())["result"]  # as a rerun reads it (None for NaN)


def refit_result(
    config: OPEStudyConfig, context: StudyContext, member: Member, setting: FormSetting
) -> dict[str, list[float]] | None:
    """Each model-based estimator's value under each FQE refit of the member's form (None without
    refits), from DIR/ope_study/ when its settings are unchanged."""
    if setting.fqe_refits < 2 or not any(fnmatch.fnmatch(member.name, glob) for glob in config.refit_members):
        return None
    path = context.run.root / "ope_study" / f"{member.name}--{setting.slug}--refits.json"
    settings = {
        **_member_settings(config, context, member, setting),
        "seed": config.seed,
        "refits": setting.fqe_refits,
    }
    key = settings_key(settings)
    if (stored := stored_if_current(path, key)) is not None:
        return stored["result"]
    policy, form = member_policy(member, context), setting.form
    pi_e = form.probabilities(policy, logged_inputs(policy, context.test), context.behaviour_test)
    pi_e = pi_e[np.arange(len(context.test.actions)), context.test.actions]
    request = FQERequest(member.name, member.fqe_identity(), policy, form, range(1, setting.fqe_refits + 1))
    fits = context.fqe.model_terms([request])[0]
    terms = [logged_terms(context.test, pi_e, context.pi_b, fit) for fit in fits]
    result = {label: [float(ESTIMATORS[name](term)[0]) for term in terms] for label, name in REFITTED.items()}
    write_json(path, finite_or_none({"key": key, "settings": settings, "result": result}))
    return json.loads(path.read_text())["result"]


def bootstrapped_estimates(terms: OffPolicyTerms, config: OPEStudyConfig) -> dict[str, dict[str, float]]:
    """Each estimator's value, 95% interval, 5th-percentile lower bound, ESS and largest weight, on
    the same patient resamples for every estimator."""
    estimates = {}
    for label, (name, clip) in BOOTSTRAPPED.items():
        # a stay with no weight has an undefined value where a resample leaves it out (0 x inf): expected
        with np.errstate(invalid="ignore"):
            result = bootstrap(
                lambda counts: ESTIMATORS[name](terms, counts, clip=clip),
                terms.n_patients,
                config.bootstrap,
                config.seed,
            )
        weights = estimator_weights(name, terms)
        estimates[label] = {
            **result.to_dict(),
            "ess": effective_sample_size(weights),
            "max_weight": float(np.max(weights)),
        }
    return estimates


def long_table(results: list[dict[str, Any]], refit_forms: list[str] = ()) -> pd.DataFrame:
    """One row per member, form and LABELS row: estimate, interval, ESS, largest weight, truth. In
    `refit_forms`, every member has the `*_refit` rows too: the plain estimate, with the interval
    widened by the refits where the member has them (else undefined, left out of the coverage)."""
    rows = []
    for result in results:
        truth = result["truth"]
        common = {
            "member": result["member"],
            "kind": result["kind"],
            "form": result["form"],
            "true_return": truth["mean_return"],
            "true_mortality": truth["mortality"],
            "true_return_se": (truth["return_ci"][1] - truth["return_ci"][0]) / (2 * Z_95),
        }
        for label, values in result["estimates"].items():
            # an undefined ESS (stored as None) is that of weights all 0: no stay carries weight
            rows.append(
                {
                    **common,
                    "estimator": label,
                    "estimate": values["estimate"],
                    "low": values["low"],
                    "high": values["high"],
                    "ess": values["ess"] or 0.0,
                    "max_weight": values["max_weight"],
                }
            )
        for label, name in REFITTED.items() if result["form"] in refit_forms else ():
            values = result["estimates"][name]
            tested = BootstrapResult(
                **{field: np.nan if values[field] is None else values[field] for field in _BOOTSTRAP_FIELDS}
            )
            # a refit whose estimate is undefined (stored as None) leaves the model's error undefined
            refits = [np.nan if value is None else value for value in (result["refits"] or {}).get(label, [])]
            widened = (
                with_model_error(tested, np.array(refits))
                if refits
                else replace(tested, low=np.nan, high=np.nan)
            )
            rows.append(
                {
                    **common,
                    "estimator": label,
                    "estimate": widened.estimate,
                    "low": widened.low,
                    "high": widened.high,
                    "ess": values["ess"] or 0.0,
                    "max_weight": values["max_weight"],
                }
            )
        wdr = result["estimates"]["wdr"]
        # a one-sided 95% bound: it covers the truth when the truth is at least the bound
        rows.append(
            {
                **common,
                "estimator": "wdr_lower_bound",
                "estimate": wdr["lower_bound"],
                "low": wdr["lower_bound"],
                "high": np.inf,
                "ess": wdr["ess"] or 0.0,
                "max_weight": wdr["max_weight"],
            }
        )
        if result["form"] == "greedy":
            rows.append(
                {
                    **common,
                    "estimator": "paper",
                    "estimate": result["paper"],
                    "low": np.nan,
                    "high": np.nan,
                    "ess": np.nan,
                    "max_weight": np.nan,
                }
            )
    return pd.DataFrame(rows).astype({"estimate": float, "low": float, "high": float, "ess": float})


_BOOTSTRAP_FIELDS = ("estimate", "low", "high", "sd", "n_resamples", "lower_bound")


def metric_table(table: pd.DataFrame) -> pd.DataFrame:
    """Per form and estimator: n scored, Spearman, regret (points), MAE, coverage, median ESS, criteria met."""
    rows = []
    for (form, estimator), group in table.groupby(["form", "estimator"], sort=False):
        estimates, truths = group["estimate"].to_numpy(), group["true_return"].to_numpy()
        finite = np.isfinite(estimates)
        row = {
            "form": form,
            "estimator": estimator,
            "n": int(finite.sum()),
            "zoo": len(group),
            "spearman": spearman(estimates, truths),
            **dict(zip(("spearman_low", "spearman_high"), spearman_interval(estimates, truths))),
            "regret": regret_points(estimates, group["true_mortality"].to_numpy()),
            "mae": float(np.mean(np.abs(estimates[finite] - truths[finite]))) if finite.any() else np.nan,
            "coverage": coverage(group["low"].to_numpy(), group["high"].to_numpy(), truths),
            "intervals": int((group["low"].notna() & group["high"].notna()).sum()),
            "median_ess": float(group["ess"].median()),
        }
        row["criteria_met"] = (
            int(row["spearman"] >= MIN_SPEARMAN)
            + int(row["regret"] <= MAX_REGRET)
            + int(row["coverage"] >= MIN_COVERAGE)
        )
        rows.append(row)
    return pd.DataFrame(rows)


def ranked(metrics: pd.DataFrame) -> pd.DataFrame:
    """Rows by the most criteria met, then the highest Spearman (undefined last), then the lowest regret."""
    order = metrics.assign(spearman_order=-metrics["spearman"].fillna(-np.inf))
    return order.sort_values(
        ["criteria_met", "spearman_order", "regret"], ascending=[False, True, True]
    ).drop(columns="spearman_order")


def recommendation(metrics: pd.DataFrame) -> pd.Series:
    """The first by `ranked` of the estimators and forms that score every member with a two-sided interval."""
    return _candidates(metrics).iloc[0]


def tied_with_recommendation(metrics: pd.DataFrame) -> pd.DataFrame:
    """The other candidates that the report cannot tell from the recommendation: as many criteria, and
    the same Spearman and regret at the precision the report shows them (2 and 1 decimals)."""
    candidates = _candidates(metrics)

    def shown(row: pd.Series) -> tuple:
        return row["criteria_met"], f"{row['spearman']:.2f}", f"{row['regret']:.1f}"

    best = shown(candidates.iloc[0])
    return candidates.iloc[1:][[shown(row) == best for _, row in candidates.iloc[1:].iterrows()]]


def _candidates(metrics: pd.DataFrame) -> pd.DataFrame:
    """The estimators and forms that score every member with a two-sided interval, `ranked`."""
    return ranked(metrics[metrics["estimator"].isin(RECOMMENDABLE) & (metrics["n"] == metrics["zoo"])])


# the report -------------------------------------------------------------------------------------------------


def _coverage(row: pd.Series) -> str:
    """The coverage, and over how many policies where only some have an interval."""
    return percent(row["coverage"]) + (f" (of {row['intervals']})" if 0 < row["intervals"] < row["n"] else "")


def _spearman(row: pd.Series) -> str:
    """Spearman with its 95% interval over the zoo's policies, where the table has one."""
    if pd.isna(row.get("spearman_low")):
        return number(row["spearman"])
    return f"{number(row['spearman'])} [{number(row['spearman_low'])}, {number(row['spearman_high'])}]"


def _reaches(row: pd.Series) -> str:
    return f"Spearman {_spearman(row)}, regret {number(row['regret'], 1)} points, coverage {_coverage(row)}"


def _criteria_verdicts(row: pd.Series) -> str:
    checks = [
        ("Spearman >= 0.8", row["spearman"] >= MIN_SPEARMAN, number(row["spearman"], 3)),
        ("regret <= 1 point", row["regret"] <= MAX_REGRET, f"{number(row['regret'], 1)} points"),
        ("coverage >= 90%", row["coverage"] >= MIN_COVERAGE, percent(row["coverage"])),
    ]
    met = [name for name, ok, _ in checks if ok]
    missed = [f"{name} ({value})" for name, ok, value in checks if not ok]
    if not missed:
        return "All three criteria are met (Spearman >= 0.8, regret <= 1 point, coverage >= 90%)."
    return (
        f"Criteria not all met: missed {', '.join(missed)}" + (f"; met {', '.join(met)}" if met else "") + "."
    )


def both_worlds_markdown(metrics: pd.DataFrame, world: str, folders: dict[str, Path] = MEASURED) -> list[str]:
    """Every estimator and form of this study beside its row in each other world's committed metric
    table (`folders`): the goals it meets on each, and those that meet every goal on all worlds."""
    tables = {world: metrics}
    for other, folder in folders.items():
        if other != world and (folder / TABLE).is_file():
            tables[other] = pd.read_csv(folder / TABLE)
    missing = [other for other in folders if other not in tables]
    keys = ["estimator", "form"]
    joined = metrics[keys].copy()
    for name, table in tables.items():
        joined = joined.merge(
            table[[*keys, "spearman", "regret", "coverage", "intervals", "criteria_met"]].add_prefix(
                f"{name}|"
            ),
            left_on=keys,
            right_on=[f"{name}|{key}" for key in keys],
            how="left",
        )
    met = [f"{name}|criteria_met" for name in tables]
    joined["all_met"] = (joined[met] == 3).all(axis=1)
    joined["total"] = joined[met].fillna(0).sum(axis=1)
    joined = joined.sort_values(["total", f"{world}|spearman"], ascending=[False, False])
    winners = joined[joined["all_met"]]
    lines = [
        f"## On {' and '.join(tables)}",
        "",
        (
            f"Every goal on {' and on '.join(tables)} (Spearman >= 0.8, regret <= 1 point, coverage >= 90%): "
            + (
                ", ".join(f"{LABELS[row.estimator]} ({row.form})" for row in winners.itertuples())
                if len(winners)
                else "no estimator and form meets them all, so `evaluate` keeps its headline and says which "
                "goal it missed where (its trust line)"
            )
            + "."
        ),
        *(
            [f"Not measured: {', '.join(missing)} (no `sepsis-rl study ope` table there yet)."]
            if missing
            else []
        ),
        "",
    ]
    header = ["estimator", "form", *[f"{name}: Spearman / regret / coverage" for name in tables], "goals met"]
    rows = []
    for row in joined.to_dict("records"):
        cells = []
        for name in tables:
            if pd.isna(row[f"{name}|criteria_met"]):
                cells.append("not measured")
                continue
            coverage = row[f"{name}|coverage"]
            cells.append(
                f"{number(row[f'{name}|spearman'])} / {number(row[f'{name}|regret'], 1)} / "
                + (
                    f"{percent(coverage)} (of {int(row[f'{name}|intervals'])})"
                    if pd.notna(coverage)
                    else "n/a"
                )
            )
        goals = " + ".join(
            f"{int(row[f'{name}|criteria_met'])}" if pd.notna(row[f"{name}|criteria_met"]) else "?"
            for name in tables
        )
        rows.append([LABELS[row["estimator"]], row["form"], *cells, f"{goals} of 3"])
    return [*lines, markdown_table(header, rows), ""]


def _truth_check(table: pd.DataFrame, run: RunFolder, config: OPEStudyConfig) -> str:
    """Whether the greedy rollouts reproduce DIR/quality's mortality where it rolled out the same patients."""
    greedy = table[(table["form"] == "greedy") & (table["estimator"] == "wdr") & (table["kind"] == "policy")]
    compared, equal = 0, 0
    for member, mortality in zip(greedy["member"], greedy["true_mortality"]):
        match = SEED_SUFFIX.fullmatch(member)
        path = run.root / "quality" / f"{match['group']}.json" if match else None
        if path is None or not path.is_file():
            continue
        quality = json.loads(path.read_text())
        if (quality["settings"]["patients"], quality["settings"]["rollout_seed"]) != (
            config.rollout_patients,
            config.rollout_seed,
        ):
            continue
        stored = [
            row["mortality"]
            for row in quality["results"]["seeds"]
            if row["seed"] == int(match["seed"]) and row["variant"] == match["group"]
        ]
        if stored:
            compared += 1
            equal += int(abs(stored[0] - mortality) < 1e-9)
    return (
        f"The greedy rollouts reproduce DIR/quality's true mortality for {equal} of the {compared} policies it "
        "has (the same patients and seed)."
        if compared
        else ""
    )


def _tie_lines(metrics: pd.DataFrame) -> list[str]:
    """A tie at the precision shown, said as one: the pick then rests on digits the report hides."""
    tied = tied_with_recommendation(metrics)
    if tied.empty:
        return []
    others = "; ".join(
        f"{LABELS[row['estimator']]}, {row['form']} ({_reaches(row)})" for _, row in tied.iterrows()
    )
    return [
        f"A tie at the precision shown, with {others}: as many criteria, the same Spearman and regret. "
        "The order picks the first by digits the report does not show: on these numbers it is a tie.",
        "",
    ]


def headline_row(metrics: pd.DataFrame) -> pd.Series | None:
    """The metric row of `evaluate`'s defaults (its headline estimator, with the refits where it
    has them, of its default form), or None where the study lacks it."""
    defaults = EvaluateConfig()
    estimator = defaults.headline_estimator + (
        "_refit" if defaults.headline_estimator in MODEL_ESTIMATORS and defaults.fqe_refits >= 2 else ""
    )
    rows = metrics[(metrics["form"] == defaults.form.describe()) & (metrics["estimator"] == estimator)]
    return None if rows.empty else rows.iloc[0]


def why_missed(table: pd.DataFrame, row: pd.Series, test_stays: int) -> list[str]:
    """Why an estimator and form misses each goal it misses, from its own estimates against the
    truth: an error as wide as the zoo's spread of true values cannot rank it; an error of one sign
    is a bias that the bootstrap's intervals do not see; regret follows from the ranking."""
    group = table[(table["estimator"] == row["estimator"]) & (table["form"] == row["form"])]
    group = group[np.isfinite(group["estimate"])]
    error = group["estimate"] - group["true_return"]
    reasons = []
    if not row["spearman"] >= MIN_SPEARMAN:
        weights = (
            ""
            if row["estimator"].startswith("dm")
            else f"; its weights rest on a median of {row['median_ess']:.0f} effective stays of {test_stays}"
        )
        reasons.append(
            f"Spearman {number(row['spearman'])}: its error (sd {number(error.std(ddof=1))} on the return "
            f"scale) against the spread of the zoo's true values (sd {number(group['true_return'].std(ddof=1))})"
            + weights
        )
    if not row["coverage"] >= MIN_COVERAGE:
        half_width = ((group["high"] - group["low"]) / 2).median()
        above = int((error > 0).sum())
        side, count = ("above", above) if above * 2 >= len(error) else ("below", len(error) - above)
        reasons.append(
            f"coverage {percent(row['coverage'])}: its intervals' median half-width {number(half_width)} "
            f"against its median absolute error {number(error.abs().median())}; it lies {side} the truth for "
            f"{count} of {len(error)} policies (mean error {error.mean():+.2f}), a bias that resampling the "
            "stays does not see"
        )
    if not row["regret"] <= MAX_REGRET:
        reasons.append(
            f"regret {number(row['regret'], 1)} points: the policy it ranks first is that much worse in truth "
            "than the zoo's best"
        )
    return reasons


def why_lines(table: pd.DataFrame, metrics: pd.DataFrame, test_stays: int) -> list[str]:
    """Why `evaluate`'s headline and the study's recommendation miss the goals they miss here."""
    lines = []
    for name, row in (
        ("`evaluate`'s headline", headline_row(metrics)),
        ("The recommendation", recommendation(metrics)),
    ):
        if row is None:
            continue
        reasons = why_missed(table, row, test_stays)
        if reasons:
            lines.append(
                f"- {name} ({LABELS[row['estimator']]}, {row['form']}) misses: " + "; ".join(reasons) + "."
            )
    return ["Why the goals are missed here:", "", *lines, ""] if lines else []


def recommendation_markdown(metrics: pd.DataFrame) -> list[str]:
    """The report's verdict from the metric table alone: the recommended estimator and form, the criteria
    it meets and misses, what each other estimator reaches, and `evaluate`'s defaults against it."""
    best = recommendation(metrics)
    row = headline_row(metrics)
    lines = [
        f"Recommended: {LABELS[best['estimator']]}, {best['form']}: {_reaches(best)}",
        "",
        *_tie_lines(metrics),
        _criteria_verdicts(best),
        "",
        "What each other estimator reaches (in its best form by the same order):",
        "",
    ]
    for estimator, group in metrics.groupby("estimator", sort=False):
        if estimator == best["estimator"]:
            continue
        top = ranked(group).iloc[0]
        scored = "" if top["n"] == top["zoo"] else f"; scores only {top['n']} of {top['zoo']} policies"
        lines.append(
            f"- {LABELS[estimator]}, {top['form']}: {_reaches(top)}, {top['criteria_met']} of 3 criteria{scored}"
        )
    if row is not None:
        same = row["estimator"] == best["estimator"] and row["form"] == best["form"]
        lines += [
            "",
            f"`evaluate`'s defaults ({LABELS[row['estimator']]} of the {row['form']} form) reach "
            f"{_reaches(row)}: "
            + (
                "the study agrees with them."
                if same
                else f"the study recommends {LABELS[best['estimator']]}, {best['form']} instead."
            ),
        ]
    return lines


def render(
    config: OPEStudyConfig,
    context: OPEReportContext,
    table: pd.DataFrame,
    metrics: pd.DataFrame,
    figures: list[Path],
    out: Path,
    command: str,
) -> str:
    kinds = pd.Series(context.member_kinds)
    truth_se = table["true_return_se"].median()
    mortality_se = 100 * np.sqrt(
        table["true_mortality"].median() * (1 - table["true_mortality"].median()) / config.rollout_patients
    )
    if context.exact:
        truth_line = (
            "- Truth: the form's exact discounted return (and mortality) on ICU-Sepsis's MDP, by dynamic "
            "programming of its per-state action distribution; a policy with history has none and is run on "
            f"{config.rollout_patients:,} stays sampled from the MDP (seed {config.rollout_seed}). "
        )
        noise_line = (
            "- The truth is exact but for the policies with history, whose return has a standard error of "
            f"about {number(table.loc[table['true_return_se'] > 0, 'true_return_se'].median())} (median)."
        )
    else:
        truth_line = (
            f"- Truth: the mean discounted return (and mortality) of a closed-loop rollout of the form on "
            f"{config.rollout_patients:,} new simulated patients (seed {config.rollout_seed}, the same for every "
            "policy). "
        )
        noise_line = (
            f"- The truth is itself an estimate: its return has a standard error of about {number(truth_se)} "
            f"(median over the zoo) and its mortality about {number(mortality_se, 1)} points, so a regret within "
            "about twice that is within noise of 0, and coverage is judged against a slightly noisy target."
        )
    references = ", ".join(REFERENCE_NAMES[name] for name in config.references)
    lines = [
        f"# Off-policy evaluation against the truth on {context.world_title}: which estimator and form to trust",
        "",
        f"Regenerate: `{command}`",
        "",
        *(
            [line, ""]
            if (
                line := made_by(
                    command, context.data_command, "Its estimates table, in [data/](data/), comes from"
                )
            )
            else []
        ),
        *recommendation_markdown(metrics),
        "",
        *why_lines(table, metrics, context.test_stays),
        *both_worlds_markdown(metrics, context.world_title),
    ]
    lines += [
        "",
        "## Setup",
        "",
        f"- Run `{context.run_root}`: {context.test_stays} test stays ({context.test_steps} steps), "
        f"reward `{EVAL_REWARD}`, gamma {GAMMA}.",
        f"- Zoo: {kinds.sum()} policies ({', '.join(f'{count} {kind}' for kind, count in kinds.items())}): "
        f"folders `{'`, `'.join(config.policies)}` under DIR/policies"
        + (f" (less `{'`, `'.join(config.exclude)}`)" if config.exclude else "")
        + f" and the references {references} (the run's KNN physician as a policy"
        + (", `ObservationRule`" if "observation-rule" in config.references else "")
        + ").",
        f"- Forms: {', '.join(setting.form.describe() for setting in config.forms)}; estimate and truth score the "
        "same form.",
        f"- pi_b: the run's KNN physician, k = {context.n_neighbors} ({context.chosen_by}), cached per split. "
        f"Q-hat: FQE of each form on train ({config.fqe.n_iterations} iterations). Intervals: {config.bootstrap} "
        f"patient-level bootstrap resamples (seed {config.seed}), the same for every estimator.",
        "- `+ FQE refits`: the same estimate, its interval widened by the Q-model's error: the estimator "
        "recomputed with FQE refitted on bootstrap resamples of the training stays (each with its own "
        "initialisation), its spread over the refits (Student's t) added in quadrature to the test-stay "
        "bootstrap's half-widths (`sepsis_rl.evaluation.bootstrap.with_model_error`); refits per form: "
        + ", ".join(
            f"{setting.form.describe()} {setting.fqe_refits}"
            for setting in config.forms
            if setting.fqe_refits
        )
        + f", for the members matching `{'`, `'.join(config.refit_members)}`.",
        (truth_line + context.truth_check).rstrip(),
        "- Spearman's interval: the 2.5th to 97.5th percentile of Spearman over 1,000 resamples of the zoo's "
        "policies with replacement, how far it could move with other, similar policies (the goals are judged "
        "on the point).",
        "- Regret: the true mortality of the policy with the highest estimate minus the lowest true mortality in the "
        "zoo (same form), in points. Coverage: share of policies whose 95% interval holds the true value (the "
        "lower bound: whose true value is at least the bound, a one-sided 95% claim). MAE: mean |estimate - true "
        "value| on the return scale. ESS: Kish's, of each estimator's normalised stay weights (DM: every stay). n: "
        "policies with a finite estimate (greedy WIS has none where no test stay follows the policy throughout).",
        noise_line,
        "- Recommended: of the estimators with a two-sided interval that score every policy (not the lower "
        "bound, not the paper protocol), the one meeting the most criteria, then the highest Spearman, then the "
        "lowest regret.",
        "- WDR clipped: each stay's WDR term clipped to [-15, 15] (the paper's code). Paper protocol (greedy rows): "
        "`evaluate --protocol paper`, the policy's own Q and softmax(Q), on the learned reward it was trained on, "
        "k = 300, clipped; policies without a Q-function (bc, the references) have none.",
        "",
        "## Every estimator and form",
        "",
        markdown_table(
            [
                "form",
                "estimator",
                "n",
                "Spearman [95% over policies]",
                "regret (points)",
                "MAE",
                "95% coverage",
            ]
            + ["median ESS"]
            + ["criteria met"],
            (
                [
                    row["form"],
                    LABELS[row["estimator"]],
                    f"{row['n']}/{row['zoo']}",
                    _spearman(row),
                    number(row["regret"], 1),
                    number(row["mae"]),
                    _coverage(row),
                    number(row["median_ess"], 1),
                    row["criteria_met"],
                ]
                for _, row in metrics.iterrows()
            ),
            align="llrrrrrrr",
        ),
        "",
        f"The references ({references}) are zoo members like the others; the best true mortality per form: "
        + ", ".join(
            f"{form} {percent(group['true_mortality'].min())} ({group.loc[group['true_mortality'].idxmin(), 'member']})"
            for form, group in table[table["estimator"] == "wdr"].groupby("form", sort=False)
        )
        + ".",
        "",
        "## Figures",
        "",
        *(f"![{path.stem}]({path.relative_to(out)})" for path in figures),
        "",
        "## The zoo",
        "",
        _zoo_table(table, config),
        "",
    ]
    return "\n".join(lines)


def _zoo_table(table: pd.DataFrame, config: OPEStudyConfig) -> str:
    """Per member and form: the truth and the recommended estimators' values (WDR, DM)."""
    forms = [setting.form.describe() for setting in config.forms]
    header = ["policy", "kind"] + [
        f"{form}: {what}"
        for form in forms
        for what in ("true mortality", "true value", "WDR [95%]", "DM", "WDR ESS")
    ]
    wdr = table[table["estimator"] == "wdr"].set_index(["member", "form"])
    dm = table[table["estimator"] == "dm"].set_index(["member", "form"])["estimate"]
    rows = []
    for member, kind in dict.fromkeys(zip(table["member"], table["kind"])):
        cells = [member, kind]
        for form in forms:
            row = wdr.loc[(member, form)]
            cells += [
                percent(row["true_mortality"]),
                number(row["true_return"]),
                f"{number(row['estimate'])} [{number(row['low'])}, {number(row['high'])}]",
                number(dm.loc[(member, form)]),
                number(row["ess"], 1),
            ]
        rows.append(cells)
    return markdown_table(header, rows, align="ll" + "r" * (len(header) - 2))


def scatter_figure(table: pd.DataFrame, metrics: pd.DataFrame, setting: FormSetting, path: Path) -> Path:
    """Estimate vs true value, one panel per estimator; values beyond the axis are drawn at its edge."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    form = setting.form.describe()
    estimators = [name for name in LABELS if name in set(table["estimator"])]
    columns, n_rows = 4, -(-len(estimators) // 4)
    figure, axes = plt.subplots(n_rows, columns, figsize=(4 * columns, 3.6 * n_rows), squeeze=False)
    # the truths of a zoo spread over a few units; estimates far off them would hide that spread
    low_edge, high_edge = table["true_return"].min() - 6, table["true_return"].max() + 6
    colours = {"policy": "tab:blue", "checkpoint": "tab:orange", "reference": "tab:green"}
    by_estimator = metrics[metrics["form"] == form].set_index("estimator")
    for axis, estimator in zip(axes.ravel(), estimators):
        rows = table[table["estimator"] == estimator]
        for kind, group in rows.groupby("kind"):
            shown = group["estimate"].clip(low_edge, high_edge)
            two_sided = np.isfinite(group["low"]) & np.isfinite(
                group["high"]
            )  # not the one-sided lower bound
            error = np.vstack(
                [
                    shown - group["low"].clip(low_edge, high_edge),
                    group["high"].clip(low_edge, high_edge) - shown,
                ]
            )
            axis.errorbar(
                group["true_return"],
                shown,
                yerr=np.where(two_sided.to_numpy(), error, 0.0),
                fmt="o",
                markersize=3,
                elinewidth=0.6,
                alpha=0.8,
                color=colours[kind],
                label=kind,
            )
        axis.plot([low_edge, high_edge], [low_edge, high_edge], color="black", linewidth=0.8)
        axis.set_xlim(table["true_return"].min() - 0.5, table["true_return"].max() + 0.5)
        axis.set_ylim(low_edge, high_edge)
        row = by_estimator.loc[estimator]
        axis.set_title(f"{LABELS[estimator]}: Spearman {number(row['spearman'])}, n {row['n']}", fontsize=9)
        axis.set_xlabel("true value (rollout mean return)")
        axis.set_ylabel("estimate")
        axis.grid(alpha=0.3)
    for axis in axes.ravel()[len(estimators) :]:
        axis.set_visible(False)
    axes[0, 0].legend(fontsize=7)
    figure.suptitle(
        f"{form} form: estimate vs truth (bars: 95% interval; values off the axis drawn at its edge)"
    )
    figure.tight_layout()
    return save_figure(path, figure)
