"""Stage `evaluate`: policies -> DIR/eval/<name>/{report.md, report.json, steps.parquet, figures/*.png}.

Off-policy evaluation on the test split against the KNN physician policy fitted on train (k chosen
on val, the neighbour counts cached per run and split: pipelines/behaviour_cache.py), always on the
real outcome reward (`reward_terminal`, or `reward_hand`) with gamma 0.99, never on a learned
reward. What is evaluated is one form of each policy (greedy, softmax, or the mixture with the
physicians), and the ground-truth rollout treats with that same form. Policy folders that differ
only by their `-s<seed>` suffix form one row: the mean +- sd over seeds, and a bootstrap interval
of that seed-mean (the same patient resamples for every seed and estimator). The headline says
"cannot tell" where the effective sample size is small or the interval overlaps the physician's.
`protocol = "paper"` adds the paper's own number beside ours: WDR with the policy's own Q and
softmax(Q), on the learned reward it was trained on, each stay clipped to [-15, 15].
With `ground_truth`, the data must come from the simulator, and each policy's true mortality is
measured by closed-loop rollout on new simulated patients.
"""

from __future__ import annotations

import glob
import json
import re
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pydantic

from pipelines.artifacts import RunFolder, record_stage, save_figure, write_json, write_parquet, write_text
from pipelines.behaviour_cache import RunPhysician, fit_run_physician
from pipelines.progress import progress_bar
from sepsis_rl.actions import N_ACTIONS
from sepsis_rl.cohort.simulator import rollout
from sepsis_rl.config import StrictConfig
from sepsis_rl.errors import UserInputError
from sepsis_rl.evaluation.behaviour import PAPER_N_NEIGHBORS, KNNBehaviourConfig
from sepsis_rl.evaluation.bootstrap import bootstrap
from sepsis_rl.evaluation.diagnostics import diagnose, returns_to_go
from sepsis_rl.evaluation.estimators import (
    ESTIMATORS,
    GAMMA,
    MODEL_ESTIMATORS,
    REWARD_BOUND,
    OffPolicyTerms,
    StepLayout,
    discounted_returns,
    effective_sample_size,
    estimator_weights,
    observed_value,
    wdr,
)
from sepsis_rl.evaluation.forms import PolicyForm
from sepsis_rl.evaluation.fqe import FQEConfig
from sepsis_rl.evaluation.mortality import MortalityCurve, estimated_mortality, fit_mortality_curve
from sepsis_rl.evaluation.off_policy import LoggedSteps, PolicyEvaluation, evaluate_policy
from sepsis_rl.evaluation.plots import (
    action_bar_chart,
    action_counts,
    action_heatmaps,
    mortality_curve_plot,
    reliability_plot,
)
from sepsis_rl.features.transform import CohortTransform
from sepsis_rl.policy import Policy, load_policy
from sepsis_rl.runtime import resolve_device, seed_everything

SEED_SUFFIX = re.compile(r"(?P<group>.+)-s(?P<seed>\d+)")
PAPER_FORM = PolicyForm("softmax", temperature=1.0)  # the paper's pi_e: softmax(Q)
PAPER_ZERO_PROBABILITY = 1e-3  # the paper's code divides by this where pi_b is 0


class EvaluateConfig(StrictConfig):
    policies: list[str] = []  # policy folders, names under DIR/policies, or globs of either
    name: str = pydantic.Field("default", pattern=r"^[A-Za-z0-9_.+-]+$")  # report folder DIR/eval/<name>
    wdr: bool = (
        True  # WDR, DR and DM with a Q-model (FQE or the policy's own); off: WIS and per-horizon WIS only
    )
    eval_reward: Literal["terminal", "hand"] = "terminal"  # the real reward every value is computed on
    q_model: Literal["fqe", "own"] = "fqe"  # Q-hat of WDR: FQE of pi_e on train, or the policy's own Q
    # the distribution evaluated and rolled out; mixture: every logged action keeps weight >= eps,
    # so the estimate rests on many stays, and it is what the ground truth then treats with
    policy_form: Literal["greedy", "softmax", "mixture"] = "mixture"
    temperature: float = pydantic.Field(1.0, gt=0)  # softmax form: softmax(Q / temperature)
    mixture_eps: float = pydantic.Field(0.5, ge=0, le=1)  # mixture form: (1 - eps) greedy + eps pi_b
    clip_stays: bool = False  # clip each stay's estimate to [-15, 15] (the paper's code) before the mean
    protocol: Literal["ours", "paper"] = "ours"  # paper: add the paper's WDR (own Q, learned reward, clipped)
    mortality_map: Literal["linear", "logistic", "bins"] = "linear"  # value -> mortality (mortality.py)
    ground_truth: bool = False  # true mortality by closed-loop rollout (simulator data only)
    ground_truth_patients: int = pydantic.Field(1000, gt=1)  # new simulated patients per rollout
    bootstrap: int = pydantic.Field(1000, ge=10)  # patient-level resamples per interval
    # "cannot tell" (and a warning) when a policy's ESS is below this share of the test stays
    small_ess_fraction: float = pydantic.Field(0.05, gt=0, le=1)
    behaviour: KNNBehaviourConfig = KNNBehaviourConfig()  # the KNN physician policy (k, grid, floor)
    fqe: FQEConfig = FQEConfig()  # fitted Q evaluation
    seed: int = pydantic.Field(0, ge=0)  # bootstrap resamples, FQE initialisation, rollout patients and draws
    device: str = "auto"  # KNN search, FQE and policy networks: auto, cpu, cuda

    @property
    def form(self) -> PolicyForm:
        return PolicyForm(self.policy_form, self.temperature, self.mixture_eps)

    @property
    def estimators(self) -> list[str]:
        """Those reported: the model-based ones only with a Q-model."""
        return [name for name in ESTIMATORS if self.wdr or name not in MODEL_ESTIMATORS]

    @property
    def headline_estimator(self) -> str:
        return "wdr" if self.wdr else "wis"


def run_evaluate(config: EvaluateConfig, run: RunFolder, quiet: bool = False) -> dict[str, Any]:
    """Fit pi_b, evaluate every policy folder, write the report, steps table and figures."""
    seed_everything(config.seed)
    device = str(resolve_device(config.device))
    reward = f"reward_{config.eval_reward}"
    paths = {split: run.require(run.split(split), "preprocess") for split in ("train", "val", "test")}
    frames = {split: pd.read_parquet(path) for split, path in paths.items()}
    state_columns = [column for column in frames["train"].columns if column.startswith("s_")]
    for split in ("val", "test"):
        if [column for column in frames[split].columns if column.startswith("s_")] != state_columns:
            raise UserInputError(f"{paths[split]}: state columns (s_*) differ from those of {paths['train']}")
    train, val, test = (
        logged_steps(frames[split], paths[split], state_columns, reward) for split in ("train", "val", "test")
    )
    folders = resolve_policy_folders(config.policies, run)
    for folder in folders:
        _check_state_columns(folder, state_columns, paths["test"])
    policies = {folder: load_policy(folder, device=device) for folder in folders}
    transform = _simulator_transform(run) if config.ground_truth else None
    out = run.eval / config.name
    form = config.form

    physician = fit_run_physician(run, train, val, config.behaviour, device, quiet)
    pi_b_all = physician.probabilities("test", test)
    pi_b = pi_b_all[np.arange(len(test.actions)), test.actions]  # the logged action's probability
    physician_terms = OffPolicyTerms.from_rows(test.layout, test.rewards, pi_b, pi_b)
    died = _stay_outcome(frames["test"], test.layout)
    stay_returns = discounted_returns(physician_terms.rewards, GAMMA)
    curve = fit_mortality_curve(stay_returns, died)
    behaviour_train = (
        physician.probabilities("train", train)
        if form.needs_behaviour and config.wdr and config.q_model == "fqe"
        else None
    )

    evaluations = {
        folder: _evaluate_folder(
            folder,
            policy,
            config,
            train,
            test,
            pi_b,
            device,
            quiet,
            behaviour_train,
            pi_b_all if form.needs_behaviour else None,
        )
        for folder, policy in policies.items()
    }
    paper = (
        paper_protocol(run, policies, physician, train, test, state_columns, device)
        if config.protocol == "paper"
        else {}
    )

    resamples = dict(n_patients=test.layout.shape[0], n_resamples=config.bootstrap, seed=config.seed)
    mortality_data = dict(mapping=config.mortality_map, returns=stay_returns, died=died)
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
        )
        for group, members in group_by_seed(folders).items()
    ]
    _add_diagnostics(rows, policies, run, test, pi_b_all)
    if config.ground_truth:
        _add_ground_truth(rows, policies, config, transform, physician, quiet)

    figures = _write_figures(out, rows, test, evaluations, group_by_seed(folders), curve, physician)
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
        "behaviour": {**config.behaviour.model_dump(), **physician.selection.to_dict()},
        "bootstrap": config.bootstrap,
        "rows": rows,
        "mortality_curve": curve.to_dict(),
        "figures": [str(path.relative_to(out)) for path in figures],
        "steps": str(steps_path.relative_to(out)),
        "warnings": _setting_warnings(config, train, curve) + _selection_warnings(physician),
    }
    report["headline"] = _headline(report)
    json_path = write_json(out / "report.json", finite_or_none(report))
    markdown_path = write_text(out / "report.md", _markdown(finite_or_none(report)))
    inputs = [*paths.values()] + [
        folder / name for folder in folders for name in ("config.json", "weights.pt")
    ]
    record_stage(
        run,
        "evaluate",
        config,
        config.seed,
        inputs=inputs,
        outputs=[json_path, markdown_path, steps_path, *figures],
    )
    summary = {row["policy"]: _summary_line(row, report["estimator"]) for row in rows}
    return {"headline": report["headline"], **summary, "report": str(markdown_path)}


def _setting_warnings(config: EvaluateConfig, train: LoggedSteps, curve: MortalityCurve) -> list[str]:
    """Settings and data under which an estimate is known to be off."""
    warnings = []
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
) -> dict[str, Any]:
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
    summary = {
        "value": value.estimate,
        "value_sd": None,
        "interval": [value.low, value.high],
        "lower_bound": value.lower_bound,
        "max_weight": 1.0 / n,
        "ess": n,
    }
    return {
        "policy": "physician",
        "folders": [],
        "seeds": 0,
        **summary,
        "per_seed": [],
        "wis": value.estimate,
        "per_horizon_wis": value.estimate,
        "small_ess": False,
        "estimators": {"observed": summary},
        "estimated_mortality": mortality.estimate,
        "estimated_mortality_interval": [mortality.low, mortality.high],
        "observed_mortality": float(mortality_data["died"].mean()),
    }


def _group_row(
    group: str,
    evaluations: list[PolicyEvaluation],
    members: list[Path],
    config: EvaluateConfig,
    mortality_data: dict[str, Any],
    resamples: dict[str, int],
    paper: list[float],
) -> dict[str, Any]:
    """One policy over its seeds, for every estimator: mean +- sd of the estimate, bootstrap interval
    and 5th percentile of the seed-mean, the largest normalised weight and the ESS (mean over seeds)."""
    clip = REWARD_BOUND if config.clip_stays else None
    terms = [evaluation.terms for evaluation in evaluations]
    estimators = {}
    for name in config.estimators:
        estimator = ESTIMATORS[name]
        per_seed = np.array([estimator(term, clip=clip)[0] for term in terms])
        seed_mean = bootstrap(
            lambda counts: np.mean([estimator(term, counts, clip=clip) for term in terms], axis=0),
            **resamples,
        )
        weights = [estimator_weights(name, term) for term in terms]
        estimators[name] = {
            "value": float(per_seed.mean()),
            "value_sd": float(per_seed.std(ddof=1)) if len(members) > 1 else 0.0,
            "per_seed": per_seed.tolist(),
            "interval": [seed_mean.low, seed_mean.high],
            "lower_bound": seed_mean.lower_bound,
            "max_weight": float(np.mean([w.max() for w in weights])),
            "ess": float(np.mean([effective_sample_size(w) for w in weights])),
        }
    headline = estimators[config.headline_estimator]
    headline_estimator = ESTIMATORS[config.headline_estimator]
    mortality = bootstrap(
        lambda counts: estimated_mortality(
            values=np.mean([headline_estimator(term, counts, clip=clip) for term in terms], axis=0),
            counts=counts,
            **mortality_data,
        ),
        **resamples,
    )
    row = {
        "policy": group,
        "folders": [str(folder) for folder in members],
        "seeds": len(members),
        **headline,
        "wis": estimators["wis"]["value"],
        "per_horizon_wis": estimators["per_horizon_wis"]["value"],
        # NaN (no stay carries weight) counts as small
        "small_ess": not headline["ess"] >= config.small_ess_fraction * terms[0].n_patients,
        "estimators": estimators,
        "estimated_mortality": mortality.estimate,
        "estimated_mortality_interval": [mortality.low, mortality.high],
    }
    if config.protocol == "paper":
        row["paper_wdr"] = float(np.mean(paper)) if paper else None
        row["paper_wdr_sd"] = float(np.std(paper, ddof=1)) if len(paper) > 1 else None
    return row


def paper_protocol(
    run: RunFolder,
    policies: dict[Path, Policy],
    physician: RunPhysician,
    train: LoggedSteps,
    test: LoggedSteps,
    state_columns: list[str],
    device: str,
) -> dict[Path, float]:
    """The paper's number per policy folder (Sepsisrl/Ours.py, WDR_estimator and its training loop):
    WDR on test with the policy's own Q and softmax(Q) as pi_e, on the reward column the policy was
    trained on (the relabelled, learned reward), pi_b the raw shares of the k = 300 nearest
    neighbours with a share of 0 read as 0.001, each stay's estimate clipped to [-15, 15]. Policies
    without a Q-function are left out."""
    if PAPER_N_NEIGHBORS > len(train.actions):
        raise UserInputError(
            f"--protocol paper: the paper's KNN counts k = {PAPER_N_NEIGHBORS} neighbours, "
            f"more than the {len(train.actions)} training states"
        )
    counts = physician.counts("test", test, PAPER_N_NEIGHBORS)[np.arange(len(test.actions)), test.actions]
    shares = counts / PAPER_N_NEIGHBORS
    pi_b = np.where(shares == 0, PAPER_ZERO_PROBABILITY, shares)
    steps_by_column: dict[str, LoggedSteps] = {}  # one read per reward column, shared by its policies
    values = {}
    for folder, policy in policies.items():
        if policy.q_values(test.states[:1]) is None:
            continue
        column = _trained_reward_column(folder)
        if column not in steps_by_column:
            table = _reward_table(run, column, folder)
            steps_by_column[column] = logged_steps(pd.read_parquet(table), table, state_columns, column)
            if not np.array_equal(steps_by_column[column].actions, test.actions):
                raise UserInputError(f"--protocol paper: {table} does not hold the rows of the test split")
        evaluation = evaluate_policy(
            policy, train, steps_by_column[column], pi_b, q_model="own", form=PAPER_FORM, device=device
        )
        values[folder] = float(wdr(evaluation.terms, clip=REWARD_BOUND)[0])
    return values


def _add_diagnostics(
    rows: list[dict[str, Any]],
    policies: dict[Path, Policy],
    run: RunFolder,
    test: LoggedSteps,
    pi_b_all: np.ndarray,
) -> None:
    """Why a policy ranks where it does (sepsis_rl.evaluation.diagnostics), the mean over its seeds; Q
    against the logged returns of the reward it was trained on, where a test table holds that reward."""
    for row in rows[1:]:
        found = []
        for folder in map(Path, row["folders"]):
            training = folder / "training.json"
            column = json.loads(training.read_text()).get("reward_column") if training.is_file() else None
            path = next(
                (
                    path
                    for path in (run.split("test", relabelled=True), run.split("test"))
                    if column and path.is_file() and column in pq.read_schema(path).names
                ),
                None,
            )
            returns = (
                returns_to_go(pd.read_parquet(path, columns=[column])[column].to_numpy(), test.layout)
                if path is not None
                else np.full(len(test.actions), np.nan)
            )
            found.append(diagnose(policies[folder], test.states, test.actions, returns, pi_b_all).to_dict())
        row["diagnostics"] = {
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
    for path in (run.split("test", relabelled=True), run.split("test")):
        if path.is_file() and column in pq.read_schema(path).names:
            return path
    raise UserInputError(
        f"--protocol paper: no test table has column {column} (the reward {folder.name} was "
        f"trained on); run `sepsis-rl relabel --run {run.root}` first"
    )


def _headline(report: dict[str, Any]) -> str:
    """One line: a ranking against the physicians only where it is supported, else "cannot tell" and what would help."""
    rows = report["rows"]
    physician, policies = rows[0], rows[1:]
    estimator = report["estimator"].upper()
    if not policies:
        return (
            f"Physician (observed): {physician['value']:.2f} [{physician['interval'][0]:.2f}, "
            f"{physician['interval'][1]:.2f}]; no policy evaluated."
        )
    low, high = physician["interval"]
    decided, undecided = [], []
    for row in policies:
        interval = row["interval"]
        if row["ess"] is None or row["small_ess"]:
            undecided.append(f"{row['policy']} (ESS {_number(row['ess'], 1)} < {report['small_ess']:.0f})")
        elif not np.all(np.isfinite(interval)) or (interval[0] <= high and low <= interval[1]):
            undecided.append(f"{row['policy']} (its interval overlaps the physician's)")
        else:
            decided.append(row)
    parts = []
    if decided:
        ranked = sorted(decided, key=lambda row: -row["value"])
        parts.append(
            ", ".join(
                f"{row['policy']} {'better' if row['interval'][0] > high else 'worse'} than the physicians "
                f"({row['value']:.2f} [{row['interval'][0]:.2f}, {row['interval'][1]:.2f}])"
                for row in ranked
            )
        )
    if undecided:
        parts.append("cannot tell for " + ", ".join(undecided))
    line = (
        f"{estimator} of the {report['form']} form vs the physicians' {physician['value']:.2f} "
        f"[{low:.2f}, {high:.2f}]: " + "; ".join(parts) + "."
    )
    if not decided:
        line = "Cannot tell: " + line
    if undecided:
        line += (
            " What would help: a softer form (`--policy-form mixture` with a larger `--mixture-eps`, or "
            "`softmax` with a higher `--temperature`) raises the ESS; more test stays narrow the intervals."
        )
    return line


def logged_steps(frame: pd.DataFrame, path: Path, state_columns: list[str], reward: str) -> LoggedSteps:
    """The design's trajectory table -> arrays, checking what the estimators rely on."""
    required = ["icustayid", "step", "action", "done", "died", reward]
    missing = [column for column in required if column not in frame.columns]
    if missing:
        raise UserInputError(f"{path}: missing column(s) {', '.join(missing)}")
    if not state_columns:
        raise UserInputError(f"{path}: no state columns (s_*)")
    if frame.empty:
        raise UserInputError(f"{path}: no rows")
    stays = frame["icustayid"].to_numpy()
    steps = frame["step"].to_numpy()
    same_stay = stays[1:] == stays[:-1]
    unsorted = np.flatnonzero((stays[1:] < stays[:-1]) | (same_stay & (steps[1:] <= steps[:-1])))
    if len(unsorted):
        raise UserInputError(f"{path}: rows not sorted by (icustayid, step) at row {unsorted[0] + 1}")
    done = frame["done"].to_numpy(dtype=bool)
    last = np.r_[~same_stay, True]
    wrong_done = np.flatnonzero(done != last)
    if len(wrong_done):
        raise UserInputError(
            f"{path}: column done must be true exactly on each stay's last step (row {wrong_done[0]})"
        )
    actions = frame["action"].to_numpy()
    bad_action = np.flatnonzero((actions < 0) | (actions >= N_ACTIONS))
    if len(bad_action):
        raise UserInputError(f"{path}: column action must be 0..{N_ACTIONS - 1} (row {bad_action[0]})")
    rewards = frame[reward].to_numpy(dtype=np.float64)
    if not np.isfinite(rewards).all():
        first = np.flatnonzero(~np.isfinite(rewards))[0]
        raise UserInputError(f"{path}: column {reward} has missing values (row {first})")
    states = frame[state_columns].to_numpy(dtype=np.float32)
    if not np.isfinite(states).all():
        first = np.flatnonzero(~np.isfinite(states).all(axis=1))[0]
        raise UserInputError(f"{path}: state columns have missing values (row {first})")
    return LoggedSteps(states, actions.astype(np.int64), rewards, done, StepLayout.from_episode_ids(stays))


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
    device: str,
    quiet: bool,
    behaviour_train: np.ndarray | None,
    behaviour_test: np.ndarray | None,
) -> PolicyEvaluation:
    if config.wdr and config.q_model == "own" and policy.q_values(test.states[:1]) is None:
        raise UserInputError(f"--q-model own: {folder} has no Q-function; use --q-model fqe")
    q_model = config.q_model if config.wdr else "none"
    total = config.fqe.n_iterations if q_model == "fqe" else 1
    with progress_bar(f"evaluate {folder.name}", total=total, quiet=quiet) as progress:
        evaluation = evaluate_policy(
            policy,
            train,
            test,
            pi_b,
            config.temperature,
            q_model,
            config.fqe,
            config.seed,
            device,
            progress,
            config.form,
            behaviour_train,
            behaviour_test,
        )
        progress(total)
    return evaluation


def _stay_outcome(frame: pd.DataFrame, layout: StepLayout) -> np.ndarray:
    """`died` on each stay's last row, one per stay in layout order."""
    return frame["died"].to_numpy(dtype=bool)[np.cumsum(layout.lengths) - 1]


def _simulator_transform(run: RunFolder) -> CohortTransform:
    """The run's fitted transform, after checking that its data came from the simulator."""
    manifest = json.loads(run.require(run.manifest, "preprocess").read_text())
    preprocess = [entry for entry in manifest["stages"] if entry["stage"] == "preprocess"]
    if not preprocess:
        raise UserInputError(f"--ground-truth: {run.manifest} records no preprocess stage")
    source = preprocess[-1]["config"].get("input")
    if source is not None:
        raise UserInputError(
            f"--ground-truth: the data of {run.root} came from {source}, not the simulator; "
            "true mortality is known only for a simulated cohort"
        )
    return CohortTransform.from_dict(json.loads(run.require(run.transform, "preprocess").read_text()))


def _add_ground_truth(
    rows: list[dict[str, Any]],
    policies: dict[Path, Policy],
    config: EvaluateConfig,
    transform: CohortTransform,
    physician: RunPhysician,
    quiet: bool,
) -> None:
    """True mortality by closed-loop rollout of the evaluated form: the same simulated patients and
    action draws (one seed) for every policy; the mixture's pi_b is the run's KNN on the simulator's states."""
    form = config.form
    for row in rows:
        is_physician = row["policy"] == "physician"
        members = ["physician"] if is_physician else [policies[Path(folder)] for folder in row["folders"]]
        results = []
        for policy in members:
            distribution = (
                None
                if is_physician
                else form.action_distribution(policy, physician.policy.action_probabilities)
            )
            with progress_bar(
                f"rollout {row['policy']}", total=config.ground_truth_patients, quiet=quiet
            ) as progress:
                results.append(
                    rollout(
                        policy,
                        config.ground_truth_patients,
                        config.seed,
                        transform,
                        GAMMA,
                        progress,
                        action_distribution=distribution,
                    )
                )
        row["true_mortality"] = float(np.mean([result.mortality for result in results]))
        row["true_mortality_ci"] = [
            float(np.mean([result.mortality_ci[end] for result in results])) for end in (0, 1)
        ]
        row["true_return"] = float(np.mean([result.mean_return for result in results]))
        row["mortality_difference"] = row["estimated_mortality"] - row["true_mortality"]
        row["value_difference"] = row["value"] - row["true_return"]


def _write_figures(
    out: Path,
    rows: list[dict[str, Any]],
    test: LoggedSteps,
    evaluations: dict[Path, PolicyEvaluation],
    groups: dict[str, list[Path]],
    curve: MortalityCurve,
    physician: RunPhysician,
) -> list[Path]:
    """Action bar chart and heatmaps (a group's counts are the mean over its seeds), mortality curve,
    and the reliability of the KNN physician on val."""
    counts = {"physician": action_counts(test.actions)}
    for group, members in groups.items():
        counts[group] = np.mean(
            [action_counts(evaluations[folder].greedy_action) for folder in members], axis=0
        )
    values = {row["policy"]: row["value"] for row in rows}
    selection = physician.selection
    return [
        save_figure(out / "figures" / "actions.png", action_bar_chart(counts)),
        save_figure(out / "figures" / "action_heatmaps.png", action_heatmaps(counts)),
        save_figure(out / "figures" / "mortality.png", mortality_curve_plot(curve, values)),
        save_figure(
            out / "figures" / "behaviour_reliability.png",
            reliability_plot(selection.calibration, f"KNN physician, k = {selection.n_neighbors} (val)"),
        ),
    ]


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


def _percent(value: float | None) -> str:
    return "n/a" if value is None or not np.isfinite(value) else f"{100 * value:.1f}%"


def _number(value: float | None, digits: int = 2) -> str:
    return "n/a" if value is None or not np.isfinite(value) else f"{value:.{digits}f}"


def _interval(bounds: list[float | None], show=_number) -> str:
    return f"[{show(bounds[0])}, {show(bounds[1])}]"


def _spread(row: dict[str, Any]) -> str:
    """` +- sd` over seeds where there are several."""
    return f" +- {_number(row['value_sd'])}" if row["seeds"] > 1 else ""


def _summary_line(row: dict[str, Any], estimator: str) -> str:
    label = "observed" if row["policy"] == "physician" else estimator
    text = (
        f"{label} {_number(row['value'])}{_spread(row)} {_interval(row['interval'])}, "
        f"est. mortality {_percent(row['estimated_mortality'])}"
    )
    if "true_mortality" in row:
        text += f", true {_percent(row['true_mortality'])}"
    return text + (", ESS small" if row["small_ess"] else "")


def _markdown(report: dict[str, Any]) -> str:
    estimator = report["estimator"].upper()
    rows = report["rows"]
    truth = any("true_mortality" in row for row in rows)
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
    header += ["true mortality", "est. - true"] if truth else []
    clip = f", each stay clipped to +-{report['clip_stays']:g}" if report["clip_stays"] else ""
    lines = [
        f"# Evaluation: {Path(report['run']).name} / {report['eval_reward']}",
        "",
        f"**Headline.** {report['headline']}",
        "",
        f"{estimator} of the **{report['form']}** form of each policy on the test split ({report['test_stays']} "
        f"stays, {report['test_steps']} steps), reward `{report['eval_reward']}`, gamma {report['gamma']}, "
        f"Q-model {report['q_model']}{clip}; KNN physician k = {behaviour['n_neighbors']} "
        f"({behaviour['chosen_by']}, floor {behaviour['probability_floor']}); {report['bootstrap']} "
        "patient-level bootstrap resamples; the physician's value is the observed mean discounted return. "
        f"'Cannot tell' below an ESS of {report['small_ess']:.0f} stays or where the 95% interval overlaps "
        "the physician's.",
        "",
        "| " + " | ".join(header) + " |",
        "|" + " --- |" * len(header),
    ]
    warnings = [f"- {warning}" for warning in report["warnings"]]
    for row in rows:
        cells = [
            row["policy"],
            str(row["seeds"] or "-"),
            f"{_number(row['value'])}{_spread(row)}",
            _interval(row["interval"]),
            _number(row["lower_bound"]),
            _number(row["ess"], 1),
            _number(row["max_weight"], 3),
            f"{_percent(row['estimated_mortality'])} {_interval(row['estimated_mortality_interval'], _percent)}",
        ]
        if paper:
            cells.append("-" if row["policy"] == "physician" else _number(row.get("paper_wdr")))
        if truth:
            cells += [_percent(row.get("true_mortality")), _percent(row.get("mortality_difference"))]
        lines.append("| " + " | ".join(cells) + " |")
        if row["small_ess"]:
            warnings.append(
                f"- **{row['policy']}**: effective sample size {_number(row['ess'], 1)} of "
                f"{report['test_stays']} stays; the estimate rests on few trajectories."
            )
    if "observed_mortality" in rows[0]:
        lines += ["", f"Observed test mortality: {_percent(rows[0]['observed_mortality'])}."]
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
        "| policy | estimator | value | 95% interval | lower bound (5th pct) | ESS | largest weight |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for row in rows:
        for name, values in row["estimators"].items():
            lines.append(
                f"| {row['policy']} | {name} | {_number(values['value'])} | {_interval(values['interval'])} | "
                f"{_number(values['lower_bound'])} | {_number(values['ess'], 1)} | "
                f"{_number(values['max_weight'], 3)} |"
            )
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
        "| policy | unsupported | pi_b(greedy) | max-Q | logged Q | G | TV | agree |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for row in rows[1:]:
        values = row["diagnostics"]
        lines.append(
            f"| {row['policy']} | {_percent(values['unsupported_share'])} | "
            f"{_number(values['physician_probability'])} | {_number(values['mean_greedy_q'], 1)} | "
            f"{_number(values['mean_logged_q'], 1)} | {_number(values['mean_return'], 1)} | "
            f"{_number(values['action_tv'])} | {_number(values['agreement'])} |"
        )
    likelihood = behaviour["val_log_likelihood"]
    lines += [
        "",
        "## Physician policy (KNN)",
        "",
        f"k = {behaviour['n_neighbors']} ({behaviour['chosen_by']}); mean log-likelihood of the logged "
        "validation actions per k:",
        "",
        "| k | " + " | ".join(likelihood) + " |",
        "|" + " --- |" * (len(likelihood) + 1),
        "| val log-likelihood | " + " | ".join(_number(value, 3) for value in likelihood.values()) + " |",
        "",
        "Calibration on val (every state and action; predicted pi_b against how often it was the logged "
        f"action): expected calibration error {_number(behaviour['calibration']['expected_calibration_error'], 4)}"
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
