"""Stage `evaluate`: policies -> DIR/eval/<name>/{report.md, report.json, steps.parquet, figures/*.png}.

Off-policy evaluation on the test split against the KNN physician policy fitted on train, always
on the real outcome reward (`reward_terminal`, or `reward_hand`) with gamma 0.99, never on a learned
reward. Policy folders that differ only by their `-s<seed>` suffix form one row: the mean +- sd
over seeds, and a bootstrap interval of that seed-mean (the same patient resamples for every seed).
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
import pydantic

from pipelines.artifacts import RunFolder, record_stage, save_figure, write_json, write_parquet, write_text
from pipelines.progress import progress_bar
from sepsis_rl.cohort.simulator import rollout
from sepsis_rl.config import StrictConfig
from sepsis_rl.errors import UserInputError
from sepsis_rl.evaluation.behaviour import N_ACTIONS, KNNBehaviourConfig, KNNBehaviourPolicy
from sepsis_rl.evaluation.bootstrap import bootstrap
from sepsis_rl.evaluation.estimators import (
    GAMMA, OffPolicyTerms, StepLayout, discounted_returns, effective_sample_size, observed_value,
    per_horizon_wis, trajectory_weights, wdr, wis,
)
from sepsis_rl.evaluation.fqe import FQEConfig
from sepsis_rl.evaluation.mortality import MortalityCurve, fit_mortality_curve
from sepsis_rl.evaluation.off_policy import LoggedSteps, PolicyEvaluation, evaluate_policy
from sepsis_rl.evaluation.plots import action_bar_chart, action_counts, action_heatmaps, mortality_curve_plot
from sepsis_rl.features.transform import CohortTransform
from sepsis_rl.policy import Policy, load_policy
from sepsis_rl.runtime import resolve_device, seed_everything

SEED_SUFFIX = re.compile(r"(?P<group>.+)-s(?P<seed>\d+)")


class EvaluateConfig(StrictConfig):
    policies: list[str] = []  # policy folders, names under DIR/policies, or globs of either
    name: str = pydantic.Field("default", pattern=r"^[A-Za-z0-9_.+-]+$")  # report folder DIR/eval/<name>
    wdr: bool = True  # WDR with a Q-model (FQE or the policy's own); off: WIS and per-horizon WIS only
    eval_reward: Literal["terminal", "hand"] = "terminal"  # the real reward every value is computed on
    q_model: Literal["fqe", "own"] = "fqe"  # Q-hat of WDR: FQE of pi_e on train, or the policy's own Q
    temperature: float = pydantic.Field(1.0, gt=0)  # pi_e = softmax(Q / temperature)
    ground_truth: bool = False  # true mortality by closed-loop rollout (simulator data only)
    ground_truth_patients: int = pydantic.Field(1000, gt=1)  # new simulated patients per rollout
    bootstrap: int = pydantic.Field(1000, ge=10)  # patient-level resamples per interval
    small_ess_fraction: float = pydantic.Field(0.1, gt=0, le=1)  # warn when ESS < this share of test stays
    behaviour: KNNBehaviourConfig = KNNBehaviourConfig()  # the KNN physician policy (k, floor)
    fqe: FQEConfig = FQEConfig()  # fitted Q evaluation
    seed: int = pydantic.Field(0, ge=0)  # bootstrap resamples, FQE initialisation, rollout patients
    device: str = "auto"  # FQE and policy networks: auto, cpu, cuda


def run_evaluate(config: EvaluateConfig, run: RunFolder, quiet: bool = False) -> dict[str, Any]:
    """Fit pi_b, evaluate every policy folder, write the report, steps table and figures."""
    seed_everything(config.seed)
    device = str(resolve_device(config.device))
    reward = f"reward_{config.eval_reward}"
    train_path = run.require(run.split("train"), "preprocess")
    test_path = run.require(run.split("test"), "preprocess")
    train_frame, test_frame = pd.read_parquet(train_path), pd.read_parquet(test_path)
    state_columns = [column for column in train_frame.columns if column.startswith("s_")]
    if [column for column in test_frame.columns if column.startswith("s_")] != state_columns:
        raise UserInputError(f"{test_path}: state columns (s_*) differ from those of {train_path}")
    train = logged_steps(train_frame, train_path, state_columns, reward)
    test = logged_steps(test_frame, test_path, state_columns, reward)
    folders = resolve_policy_folders(config.policies, run)
    for folder in folders:
        _check_state_columns(folder, state_columns, test_path)
    policies = {folder: load_policy(folder, device=device) for folder in folders}
    transform = _simulator_transform(run) if config.ground_truth else None
    out = run.eval / config.name

    with progress_bar("physician (KNN)", total=len(test.actions), quiet=quiet) as progress:
        physician = KNNBehaviourPolicy(config.behaviour).fit(train.states, train.actions)
        pi_b_all = physician.action_probabilities(test.states, progress=progress)
    pi_b = pi_b_all[np.arange(len(test.actions)), test.actions]  # the logged action's probability
    physician_terms = OffPolicyTerms.from_rows(test.layout, test.rewards, pi_b, pi_b)
    died = _stay_outcome(test_frame, test.layout)
    curve = fit_mortality_curve(discounted_returns(physician_terms.rewards, GAMMA), died)

    evaluations = {folder: _evaluate_folder(folder, policy, config, train, test, pi_b, device, quiet)
                   for folder, policy in policies.items()}

    resamples = dict(n_patients=test.layout.shape[0], n_resamples=config.bootstrap, seed=config.seed)
    rows = [_physician_row(physician_terms, died, curve, resamples)]
    rows += [_group_row(group, [evaluations[folder] for folder in members], members, config, curve, resamples)
             for group, members in group_by_seed(folders).items()]
    if config.ground_truth:
        _add_ground_truth(rows, policies, config, transform, quiet)

    figures = _write_figures(out, rows, test, evaluations, group_by_seed(folders), curve)
    steps_path = write_parquet(out / "steps.parquet", _steps_table(test_frame, test, pi_b, evaluations))
    report = {
        "run": str(run.root), "estimator": "wdr" if config.wdr else "wis", "eval_reward": reward,
        "gamma": GAMMA, "q_model": config.q_model if config.wdr else None, "temperature": config.temperature,
        "test_stays": int(test.layout.shape[0]), "test_steps": len(test.actions),
        "behaviour": config.behaviour.model_dump(), "bootstrap": config.bootstrap,
        "rows": rows, "mortality_curve": curve.to_dict(),
        "figures": [str(path.relative_to(out)) for path in figures], "steps": str(steps_path.relative_to(out)),
        "warnings": _setting_warnings(config, train),
    }
    json_path = write_json(out / "report.json", _finite_or_none(report))
    markdown_path = write_text(out / "report.md", _markdown(report))
    inputs = [train_path, test_path] + [folder / name for folder in folders for name in ("config.json", "weights.pt")]
    record_stage(run, "evaluate", config, config.seed, inputs=inputs,
                 outputs=[json_path, markdown_path, steps_path, *figures])
    summary = {row["policy"]: _summary_line(row, report["estimator"]) for row in rows}
    return {**summary, "report": str(markdown_path)}


def _setting_warnings(config: EvaluateConfig, train: LoggedSteps) -> list[str]:
    """Settings under which the estimate is known to be off."""
    longest = train.layout.shape[1]
    if config.wdr and config.q_model == "fqe" and config.fqe.n_iterations < longest:
        return [f"FQE ran {config.fqe.n_iterations} iterations but stays last up to {longest} steps: "
                "Q-hat has not propagated the outcome back to the first steps (raise fqe.n_iterations)."]
    return []


def _physician_row(terms: OffPolicyTerms, died: np.ndarray, curve: MortalityCurve,
                   resamples: dict[str, int]) -> dict[str, Any]:
    """The physician's value: the observed mean discounted return (every ratio 1, ESS = stays)."""
    value = bootstrap(lambda counts: observed_value(terms, counts), **resamples)
    return {
        "policy": "physician", "folders": [], "seeds": 0, "value": value.estimate, "value_sd": None,
        "per_seed": [], "interval": [value.low, value.high], "wis": value.estimate,
        "per_horizon_wis": value.estimate, "ess": float(terms.n_patients), "small_ess": False,
        "estimated_mortality": curve.estimate(value.estimate), "observed_mortality": float(died.mean()),
    }


def _group_row(group: str, evaluations: list[PolicyEvaluation], members: list[Path], config: EvaluateConfig,
               curve: MortalityCurve, resamples: dict[str, int]) -> dict[str, Any]:
    """One policy over its seeds: mean +- sd of the estimate, bootstrap interval of the seed-mean."""
    estimator = wdr if config.wdr else wis
    terms = [evaluation.terms for evaluation in evaluations]
    per_seed = np.array([estimator(term)[0] for term in terms])
    seed_mean = bootstrap(lambda counts: np.mean([estimator(term, counts) for term in terms], axis=0), **resamples)
    ess = float(np.mean([effective_sample_size(trajectory_weights(term)) for term in terms]))
    return {
        "policy": group, "folders": [str(folder) for folder in members], "seeds": len(members),
        "value": float(per_seed.mean()), "value_sd": float(per_seed.std(ddof=1)) if len(members) > 1 else 0.0,
        "per_seed": per_seed.tolist(), "interval": [seed_mean.low, seed_mean.high],
        "wis": float(np.mean([wis(term)[0] for term in terms])),
        "per_horizon_wis": float(np.mean([per_horizon_wis(term)[0] for term in terms])),
        "ess": ess, "small_ess": ess < config.small_ess_fraction * terms[0].n_patients,
        "estimated_mortality": curve.estimate(float(per_seed.mean())),
    }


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
        raise UserInputError(f"{path}: column done must be true exactly on each stay's last step (row {wrong_done[0]})")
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
                Path(path) for path in glob.glob(spec))
            matches = [path for path in matches if path.is_dir()]
        else:
            matches = [path for path in (Path(spec), run.policies / spec) if path.is_dir()][:1]
        if not matches:
            raise UserInputError(f"--policy {spec}: no policy folder {spec} or {run.policies / spec}; "
                                 f"run `sepsis-rl train-policy --run {run.root}` first")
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


def _evaluate_folder(folder: Path, policy: Policy, config: EvaluateConfig, train: LoggedSteps, test: LoggedSteps,
                     pi_b: np.ndarray, device: str, quiet: bool) -> PolicyEvaluation:
    if config.wdr and config.q_model == "own" and policy.q_values(test.states[:1]) is None:
        raise UserInputError(f"--q-model own: {folder} has no Q-function; use --q-model fqe")
    q_model = config.q_model if config.wdr else "none"
    total = config.fqe.n_iterations if q_model == "fqe" else 1
    with progress_bar(f"evaluate {folder.name}", total=total, quiet=quiet) as progress:
        evaluation = evaluate_policy(policy, train, test, pi_b, config.temperature, q_model, config.fqe,
                                     config.seed, device, progress)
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
        raise UserInputError(f"--ground-truth: the data of {run.root} came from {source}, not the simulator; "
                             "true mortality is known only for a simulated cohort")
    return CohortTransform.from_dict(json.loads(run.require(run.transform, "preprocess").read_text()))


def _add_ground_truth(rows: list[dict[str, Any]], policies: dict[Path, Policy], config: EvaluateConfig,
                      transform: CohortTransform, quiet: bool) -> None:
    """True mortality by closed-loop rollout: the same simulated patients (one seed) for every policy."""
    for row in rows:
        is_physician = row["policy"] == "physician"
        members = ["physician"] if is_physician else [policies[Path(folder)] for folder in row["folders"]]
        results = []
        for policy in members:
            with progress_bar(f"rollout {row['policy']}", total=config.ground_truth_patients, quiet=quiet) as progress:
                results.append(rollout(policy, config.ground_truth_patients, config.seed, transform, GAMMA, progress))
        row["true_mortality"] = float(np.mean([result.mortality for result in results]))
        row["true_mortality_ci"] = [float(np.mean([result.mortality_ci[end] for result in results])) for end in (0, 1)]
        row["true_return"] = float(np.mean([result.mean_return for result in results]))
        row["mortality_difference"] = row["estimated_mortality"] - row["true_mortality"]


def _write_figures(out: Path, rows: list[dict[str, Any]], test: LoggedSteps, evaluations: dict[Path, PolicyEvaluation],
                   groups: dict[str, list[Path]], curve: MortalityCurve) -> list[Path]:
    """Action bar chart and heatmaps (a group's counts are the mean over its seeds), mortality curve."""
    counts = {"physician": action_counts(test.actions)}
    for group, members in groups.items():
        counts[group] = np.mean([action_counts(evaluations[folder].greedy_action) for folder in members], axis=0)
    values = {row["policy"]: row["value"] for row in rows}
    return [
        save_figure(out / "figures" / "actions.png", action_bar_chart(counts)),
        save_figure(out / "figures" / "action_heatmaps.png", action_heatmaps(counts)),
        save_figure(out / "figures" / "mortality.png", mortality_curve_plot(curve, values)),
    ]


def _steps_table(frame: pd.DataFrame, test: LoggedSteps, pi_b: np.ndarray,
                 evaluations: dict[Path, PolicyEvaluation]) -> pd.DataFrame:
    """One row per test step and policy folder: every term behind the estimate, to audit or recompute."""
    columns = ["policy", "icustayid", "step", "action", "reward", "pi_b", "pi_e", "q_hat", "v_hat", "greedy_action"]
    tables = [pd.DataFrame({
        "policy": folder.name, "icustayid": frame["icustayid"].to_numpy(), "step": frame["step"].to_numpy(),
        "action": test.actions, "reward": test.rewards, "pi_b": pi_b, "pi_e": evaluation.pi_e,
        "q_hat": evaluation.q_hat, "v_hat": evaluation.v_hat, "greedy_action": evaluation.greedy_action,
    }) for folder, evaluation in evaluations.items()]
    return pd.concat(tables, ignore_index=True) if tables else pd.DataFrame(columns=columns)


def _finite_or_none(value: Any) -> Any:
    """JSON has no NaN: an undefined number (e.g. an ESS of no consistent trajectory) becomes null."""
    if isinstance(value, dict):
        return {key: _finite_or_none(item) for key, item in value.items()}
    if isinstance(value, list):
        return [_finite_or_none(item) for item in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if np.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def _percent(value: float | None) -> str:
    return "n/a" if value is None or not np.isfinite(value) else f"{100 * value:.1f}%"


def _spread(row: dict[str, Any]) -> str:
    """` +- sd` over seeds where there are several."""
    return f" +- {row['value_sd']:.2f}" if row["seeds"] > 1 else ""


def _summary_line(row: dict[str, Any], estimator: str) -> str:
    spread = _spread(row)
    low, high = row["interval"]
    label = "observed" if row["policy"] == "physician" else estimator
    text = (f"{label} {row['value']:.2f}{spread} [{low:.2f}, {high:.2f}], "
            f"est. mortality {_percent(row['estimated_mortality'])}")
    if "true_mortality" in row:
        text += f", true {_percent(row['true_mortality'])}"
    return text + (", ESS small" if row["small_ess"] else "")


def _markdown(report: dict[str, Any]) -> str:
    estimator = report["estimator"].upper()
    truth = any("true_mortality" in row for row in report["rows"])
    header = ["policy", "seeds", f"{estimator} (mean +- sd over seeds)", "95% interval", "WIS", "per-horizon WIS",
              "ESS", "est. mortality"] + (["true mortality", "est. - true"] if truth else [])
    lines = [f"# Evaluation: {Path(report['run']).name} / {report['eval_reward']}", "",
             f"{estimator} on the test split ({report['test_stays']} stays, {report['test_steps']} steps), "
             f"reward `{report['eval_reward']}`, gamma {report['gamma']}, Q-model {report['q_model']}, "
             f"temperature {report['temperature']}, KNN physician k = {report['behaviour']['n_neighbors']} "
             f"(floor {report['behaviour']['probability_floor']}), {report['bootstrap']} patient-level bootstrap "
             "resamples. The physician's value is the observed mean discounted return.", "",
             "| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    warnings = [f"- {warning}" for warning in report["warnings"]]
    for row in report["rows"]:
        cells = [row["policy"], str(row["seeds"] or "-"), f"{row['value']:.2f}{_spread(row)}",
                 f"[{row['interval'][0]:.2f}, {row['interval'][1]:.2f}]", f"{row['wis']:.2f}",
                 f"{row['per_horizon_wis']:.2f}", f"{row['ess']:.1f}", _percent(row["estimated_mortality"])]
        if truth:
            cells += [_percent(row.get("true_mortality")), _percent(row.get("mortality_difference"))]
        lines.append("| " + " | ".join(cells) + " |")
        if row["small_ess"]:
            warnings.append(f"- **{row['policy']}**: effective sample size {row['ess']:.1f} of {report['test_stays']} "
                            "stays; the estimate rests on few trajectories and may be unreliable.")
    if "observed_mortality" in report["rows"][0]:
        lines += ["", f"Observed test mortality: {_percent(report['rows'][0]['observed_mortality'])}."]
    if warnings:
        lines += ["", "## Warnings", *warnings]
    lines += ["", "## Figures", *(f"![{Path(path).stem}]({path})" for path in report["figures"]), "",
              f"Every weight and model term behind the estimates: `{report['steps']}`.", ""]
    return "\n".join(lines)
