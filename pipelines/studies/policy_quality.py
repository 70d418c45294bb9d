"""Regenerate reports/policy_quality.md and reports/figures/policy_quality_*.png: true mortality of
every learner and reward on the simulator, with the diagnostics that explain the ranking (and,
with `source = "icu-sepsis"`, the same on ICU-Sepsis's MDP: reports/icu_sepsis/).

    sepsis-rl study policy-quality [--config FILE.toml] [--run DIR] [--out reports] [--only GLOB]

One run (preprocess, the reward models its rewards need, relabel) is made in `--run` when it is
not there: simulated, or logged on ICU-Sepsis's MDP (`source`). Then every variant (the algo x reward grid with each algorithm's defaults,
and the ablation rows, each one knob away from a default) is trained with `train-policy` on the
run's train split, 3 seeds, and each seed's greedy policy gets its truth from the run's world
(`pipelines.studies.worlds`): rolled out in the simulator on the same new patients (common random
numbers), beside the physician, `ObservationRule`, no treatment and the oracle; or exact on
ICU-Sepsis's MDP (sampled for a policy with history), beside its physicians, random and optimal. On the test split: the diagnostics of `sepsis_rl.evaluation.diagnostics` against
the KNN physician policy (k by validation log-likelihood), and each greedy policy's WDR on the true
outcome reward (Q-hat by FQE on train, the seeds' fits stacked) with its patients' 95% bootstrap
interval. Along training: each checkpoint's
policy (`--keep-checkpoints`) is rolled out on fewer patients, for the variants in `curves`.

Resumable: each variant's results go to DIR/quality/<variant>.json with the settings they were
made with, and a rerun skips every variant whose settings are unchanged.
"""

from __future__ import annotations

import fnmatch
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd
import pydantic

from pipelines.run.artifacts import (
    RunFolder,
    save_figure,
    write_json,
    write_table,
    write_text,
)
from pipelines.run.behaviour_cache import fit_run_physician
from pipelines.run.progress import progress_bar
from pipelines.stages.config import FitRewardConfig, PreprocessConfig, RelabelConfig, TrainPolicyConfig
from pipelines.stages.fit_reward import run_fit_reward
from pipelines.stages.preprocess import run_preprocess
from pipelines.stages.relabel import run_relabel
from pipelines.stages.train_policy import policy_name, run_train_policy
from pipelines.studies.resumable import (
    commit_data,
    committed_data,
    made_by,
    resolved_algo_settings,
    settings_key,
    stored_if_current,
)
from pipelines.studies.worlds import IcuSepsisWorld, SimulatorWorld, world_of
from sepsis_rl.config import StrictConfig
from sepsis_rl.data.schema import REWARD_MODEL_OF, reward_column
from sepsis_rl.data.table import read_trajectories
from sepsis_rl.data.views import logged_steps
from sepsis_rl.evaluation.bootstrap import bootstrap
from sepsis_rl.evaluation.config import KNNBehaviourConfig, Selector
from sepsis_rl.evaluation.diagnostics import diagnose
from sepsis_rl.evaluation.estimators import GAMMA, OffPolicyTerms, observed_value, wdr
from sepsis_rl.evaluation.forms import PolicyForm
from sepsis_rl.evaluation.off_policy import FQEFit, fqe_model_terms, logged_terms
from sepsis_rl.evaluation.verdict import PairedDifference, paired_difference
from sepsis_rl.markdown import markdown_table, number, percent
from sepsis_rl.policy.base import Policy, logged_inputs
from sepsis_rl.policy.ensemble import SeedEnsemble
from sepsis_rl.policy.registry import ALGORITHMS, load_policy
from sepsis_rl.policy.trainer import GradientLearner

# learners that read no reward column: bc clones the logged actions, mb-ppo learns from its model's
# own reward (its death head's, or SOFA's), so each runs once, on the grid's first reward
IGNORE_THE_REWARD = ("bc", "mb-ppo")


class Variant(StrictConfig):
    name: str  # policy folder stem
    algo: str
    reward: str
    knob: str = "default"  # what the ablation changes, for the report
    algo_config: dict[str, Any] = {}
    select: Selector = "none"
    steps: int | None = None  # gradient steps; None: the report's `steps`
    ensemble: bool = False  # also roll out the seeds' ensemble (the mean Q of the seeds, see SeedEnsemble)
    against: str | None = None  # the variant it is compared with; None: the grid's <algo>-<reward>


class PolicyQualityConfig(StrictConfig):
    source: Literal["synthetic", "icu-sepsis"] = pydantic.Field(
        "synthetic",
        description="the run's stays: simulated, or logged on ICU-Sepsis's MDP (preprocess --source)",
    )
    observation_noise: float = pydantic.Field(
        0.0, ge=0, description="icu-sepsis: SD of the noise on each observed state (preprocess's flag)"
    )
    patients: int = pydantic.Field(5000, gt=0, description="stays of the run")
    seed: int = pydantic.Field(0, ge=0, description="cohort and split seed")
    reward_steps: int = pydantic.Field(
        5000, gt=0, description="fit-reward steps (preference and rrd-unbiased)"
    )
    algos: list[str] = list(ALGORITHMS)
    rewards: list[str] = ["terminal", "hand", "preference", "ircr", "rrd-unbiased"]
    seeds: list[int] = [0, 1, 2]
    steps: int = pydantic.Field(20_000, gt=0, description="gradient steps of every gradient learner")
    algo_configs: dict[str, dict[str, Any]] = {}  # per algo, e.g. fewer trees for fqi-rf
    algo_seeds: dict[str, list[int]] = {}  # per algo, where `seeds` would take too long (fqi-rf)
    # per algo, where `steps` means another length (mb-ppo's PPO updates: its default 1,000)
    algo_steps: dict[str, int] = {}
    ablations: list[Variant] = []
    curves: list[str] = []  # variant names whose checkpoints are rolled out along training
    ensembles: list[str] = []  # grid variants whose seed ensemble is rolled out too
    rollout_patients: int = pydantic.Field(
        4000,
        gt=0,
        description="new patients per policy (common random numbers; icu-sepsis: for a policy with history)",
    )
    rollout_seed: int = pydantic.Field(1, ge=0, description="which new patients")
    curve_patients: int = pydantic.Field(1000, gt=0, description="new patients per checkpoint")
    device: str = "cpu"

    def baselines(self) -> dict[str, str]:
        """Each variant's (and seed ensemble's) comparison in the report."""
        baselines = {}
        for variant in self.grid():
            baselines[variant.name] = variant.against or f"{variant.algo}-{variant.reward}"
            if variant.ensemble:
                baselines[f"{variant.name}-ensemble"] = variant.name
        return baselines

    def grid(self) -> list[Variant]:
        """Every algo x reward with the algorithm's defaults; one reward for those that ignore it."""
        variants = []
        for algo in self.algos:
            for reward in self.rewards[:1] if algo in IGNORE_THE_REWARD else self.rewards:
                name = f"{algo}-{reward}"
                variants.append(
                    Variant(
                        name=name,
                        algo=algo,
                        reward=reward,
                        algo_config=self.algo_configs.get(algo, {}),
                        ensemble=name in self.ensembles,
                    )
                )
        return variants + list(self.ablations)


def build_report(
    config: PolicyQualityConfig,
    run: RunFolder,
    out: Path,
    command: str,
    quiet: bool = False,
    only: str | None = None,
    data_command: str | None = None,
) -> Path | None:
    """Run every variant not done yet and write the report; with `only`, just those variants (no
    report). The results tables and the report's context go to OUT/data/ (`render_from_data`
    rebuilds the report from them); `command` heads the report, `data_command` (what made the
    tables, where it differs) follows it."""
    prepare_run(config, run, quiet)
    world = world_of(run, config.rollout_patients, config.rollout_seed)
    references = reference_results(config, run, world)
    diagnostics = _DiagnosticContext(run)
    rows, curves = [], []
    for variant in config.grid():
        if only is not None and not fnmatch.fnmatch(variant.name, only):
            continue
        result = variant_results(config, variant, run, world, diagnostics, quiet)
        rows += result["seeds"]
        curves += result["curve"]
    if only is not None:
        return None
    seeds, curves = pd.DataFrame(rows), pd.DataFrame(curves)
    write_table(run.root / "quality" / "seeds.csv", seeds)
    context = ReportContext.of(config, run, world, references, diagnostics.physician_value, data_command)
    commit_data(
        out, SEEDS_TABLE, seeds, CONTEXT_FILE, {"config": config.model_dump(mode="json"), **asdict(context)}
    )
    if not curves.empty:
        write_table(out / "data" / CURVES_TABLE, curves)
    return _write(config, seeds, curves, context, out, command)


def render_from_data(out: Path, command: str) -> Path:
    """The report again from OUT/data/ alone (what `build_report` committed there)."""
    seeds_path, stored = committed_data(out, SEEDS_TABLE, CONTEXT_FILE)
    config = PolicyQualityConfig.model_validate(stored.pop("config"))
    curves_path = out / "data" / CURVES_TABLE
    curves = pd.read_csv(curves_path) if curves_path.is_file() else pd.DataFrame()
    return _write(config, pd.read_csv(seeds_path), curves, ReportContext(**stored), out, command)


def _write(
    config: PolicyQualityConfig,
    seeds: pd.DataFrame,
    curves: pd.DataFrame,
    context: ReportContext,
    out: Path,
    command: str,
) -> Path:
    _figures(summarise(seeds), seeds, curves, context.references, out / "figures")
    return write_text(out / "policy_quality.md", render(config, seeds, curves, context, command))


SEEDS_TABLE, CURVES_TABLE = "policy_quality_seeds.csv", "policy_quality_curves.csv"
CONTEXT_FILE = "policy_quality_context.json"


@dataclass(frozen=True)
class ReportContext:
    """What the report reads besides its results tables, kept beside them in OUT/data/: the
    references' truths, the physicians' realised return on test, the reward models' val metrics
    (as lines), the world, and the command that made the tables."""

    references: dict[str, dict]
    physician_value: float
    reward_model_lines: str
    world_title: str
    world_description: str
    exact: bool
    data_command: str | None = None

    @classmethod
    def of(
        cls,
        config: PolicyQualityConfig,
        run: RunFolder,
        world: SimulatorWorld | IcuSepsisWorld,
        references: dict[str, dict],
        physician_value: float,
        data_command: str | None = None,
    ) -> ReportContext:
        return cls(
            references,
            physician_value,
            _reward_model_lines(run, {variant.reward for variant in config.grid()}),
            world.title,
            world.describe(),
            isinstance(world, IcuSepsisWorld),
            data_command,
        )


def prepare_run(config: PolicyQualityConfig, run: RunFolder, quiet: bool) -> None:
    """preprocess, fit-reward (the models of the rewards the variants learn from) and relabel,
    where not done yet."""
    if not run.split("train").is_file():
        preprocess = PreprocessConfig(
            patients=config.patients,
            seed=config.seed,
            source=config.source,
            observation_noise=config.observation_noise,
        )
        run_preprocess(preprocess, run, quiet)
    models = sorted(
        {REWARD_MODEL_OF[variant.reward] for variant in config.grid() if variant.reward in REWARD_MODEL_OF}
    )
    for method in models:
        if not (run.reward / method / "model.pt").is_file():
            run_fit_reward(
                FitRewardConfig(
                    method=method, steps=config.reward_steps, seed=config.seed, device=config.device
                ),
                run,
                quiet,
            )
    fitted = any((run.reward / method / "model.pt").is_file() for method in models)
    if fitted and not run.split("test", relabelled=True).is_file():  # (nothing to relabel with: none)
        run_relabel(RelabelConfig(device=config.device), run, quiet)


def reference_results(
    config: PolicyQualityConfig, run: RunFolder, world: SimulatorWorld | IcuSepsisWorld
) -> dict[str, dict]:
    """The world's reference policies' truths (DIR/quality/references.json, kept while unchanged)."""
    path = run.root / "quality" / "references.json"
    settings = {"patients": config.rollout_patients, "seed": config.rollout_seed}
    if path.is_file() and json.loads(path.read_text())["settings"] == settings:
        return json.loads(path.read_text())["results"]
    results = world.reference_truths()
    write_json(path, {"settings": settings, "results": results})
    return results


class _DiagnosticContext:
    """The test split and the KNN pi_b of its states (fitted on train, k by val), computed once."""

    def __init__(self, run: RunFolder) -> None:
        tables = {
            name: read_trajectories(
                run.split(name, relabelled=run.split(name, relabelled=True).is_file()), ["reward_terminal"]
            )
            for name in ("train", "val", "test")
        }
        self.frame = tables["test"].frame
        steps = {name: logged_steps(table, "reward_terminal") for name, table in tables.items()}
        physician = fit_run_physician(run, steps["train"], steps["val"], KNNBehaviourConfig())
        self.train, self.test = steps["train"], steps["test"]
        self.pi_b = physician.probabilities("test", self.test)
        self.logged_pi_b = self.pi_b[np.arange(len(self.test.actions)), self.test.actions]
        logged = OffPolicyTerms.from_rows(
            self.test.layout, self.test.rewards, self.logged_pi_b, self.logged_pi_b
        )
        self.physician_value = float(observed_value(logged)[0])  # the realised return WDR is read against

    def diagnose(self, policy, reward: str) -> dict[str, Any]:
        """On the test split, with the logged stays' returns on the policy's own reward."""
        returns = self.test.layout.returns_to_go(
            self.frame[reward_column(reward)].to_numpy(np.float64), GAMMA
        )
        return diagnose(
            policy, logged_inputs(policy, self.test), self.test.actions, returns, self.pi_b
        ).to_dict()

    def greedy_wdr(self, policies: list[Policy]) -> list[dict[str, float]]:
        """Each greedy policy's WDR on the test split's true outcome reward (what the rollout's
        mortality is comparable with), Q-hat by FQE on train, with its patients' 95% interval."""
        greedy = PolicyForm("greedy")
        pi_e_train = [greedy.probabilities(policy, logged_inputs(policy, self.train)) for policy in policies]
        pi_e_test = [greedy.probabilities(policy, logged_inputs(policy, self.test)) for policy in policies]
        fits = [FQEFit(index) for index in range(len(policies))]
        models = fqe_model_terms(self.train, self.test, pi_e_train, pi_e_test, fits)
        results = []
        for pi_e, model in zip(pi_e_test, models):
            logged_pi_e = pi_e[np.arange(len(self.test.actions)), self.test.actions]
            terms = logged_terms(self.test, logged_pi_e, self.logged_pi_b, model)
            interval = bootstrap(lambda counts, terms=terms: wdr(terms, counts), terms.n_patients)
            results.append({"wdr": interval.estimate, "wdr_low": interval.low, "wdr_high": interval.high})
        return results


def variant_results(
    config: PolicyQualityConfig,
    variant: Variant,
    run: RunFolder,
    world: SimulatorWorld | IcuSepsisWorld,
    context: _DiagnosticContext,
    quiet: bool,
) -> dict[str, list[dict]]:
    """Train (3 seeds), score in the world and diagnose one variant, or read its results when unchanged."""
    path = run.root / "quality" / f"{variant.name}.json"
    gradient = issubclass(ALGORITHMS[variant.algo], GradientLearner)
    seeds = config.algo_seeds.get(variant.algo, config.seeds)
    steps = (variant.steps or config.algo_steps.get(variant.algo, config.steps)) if gradient else None
    # the algorithm's settings with its defaults filled in: a changed default makes the results stale
    resolved = resolved_algo_settings(variant.algo, variant.algo_config)
    settings = {
        "variant": variant.model_dump(
            mode="json", exclude={"against"}
        ),  # `against` only places it in the report
        "algo_settings": resolved,
        "seeds": seeds,
        "steps": steps,
        "patients": config.rollout_patients,
        "rollout_seed": config.rollout_seed,
        "curve": variant.name in config.curves,
        "curve_patients": config.curve_patients,
    }
    key = settings_key(settings)
    stored = stored_if_current(path, key)
    if stored is not None:
        return stored["results"]
    train = TrainPolicyConfig(
        algo=variant.algo,
        reward=variant.reward,
        seeds=seeds,
        name=variant.name,
        steps=steps,
        device=config.device,
        algo_config=variant.algo_config,
        select=variant.select,
        keep_checkpoints=gradient and variant.name in config.curves,
    )
    run_train_policy(train, run, quiet=quiet)
    results: dict[str, list[dict]] = {"seeds": [], "curve": []}
    described = {
        "variant": variant.name,
        "algo": variant.algo,
        "reward": variant.reward,
        "knob": variant.knob,
    }
    policies = [load_policy(run.policies / policy_name(variant.name, seed)) for seed in seeds]
    estimates = context.greedy_wdr(policies)
    with progress_bar(f"roll out {variant.name}", total=len(seeds), quiet=quiet) as progress:
        for index, (seed, policy, estimate) in enumerate(zip(seeds, policies, estimates)):
            folder = run.policies / policy_name(variant.name, seed)
            truth = world.truth(policy)
            training = json.loads((folder / "training.json").read_text())
            results["seeds"].append(
                {
                    **described,
                    "seed": seed,
                    "mortality": truth["mortality"],
                    "mortality_low": truth["mortality_ci"][0],
                    "mortality_high": truth["mortality_ci"][1],
                    "truth_patients": truth["patients"],
                    "selected_step": training.get("selected_step"),
                    **estimate,
                    **context.diagnose(policy, variant.reward),
                }
            )
            for checkpoint in sorted((folder / "checkpoints").glob("step-*"), key=lambda p: int(p.name[5:])):
                policy = load_policy(checkpoint)
                truth = world.truth(policy, config.curve_patients)
                results["curve"].append(
                    {
                        **described,
                        "seed": seed,
                        "step": int(checkpoint.name[5:]),
                        "mortality": truth["mortality"],
                        **context.diagnose(policy, variant.reward),
                    }
                )
            progress(index + 1, len(seeds))
    if variant.ensemble:
        ensemble = SeedEnsemble(policies)
        truth = world.truth(ensemble)
        results["seeds"].append(
            {
                **described,
                "variant": f"{variant.name}-ensemble",
                "knob": "seed ensemble",
                "seed": -1,
                "mortality": truth["mortality"],
                "mortality_low": truth["mortality_ci"][0],
                "mortality_high": truth["mortality_ci"][1],
                "truth_patients": truth["patients"],
                "selected_step": None,
                **context.diagnose(ensemble, variant.reward),
            }
        )
    write_json(path, {"key": key, "settings": settings, "results": results})
    return results


# the report ------------------------------------------------------------------------------------------------


def summarise(seeds: pd.DataFrame) -> pd.DataFrame:
    """One row per variant: mean over seeds and the seeds' range (of true mortality and of WDR)."""
    if "wdr" not in seeds:  # results stored before the study estimated WDR: their WDR cells stay empty
        seeds = seeds.assign(wdr=np.nan)
    rows = []
    for name, group in seeds.groupby("variant", sort=False):
        first = group.iloc[0]
        rows.append(
            {
                "variant": name,
                "algo": first["algo"],
                "reward": first["reward"],
                "knob": first["knob"],
                "mortality": group["mortality"].mean(),
                "seed_min": group["mortality"].min(),
                "seed_max": group["mortality"].max(),
                "wdr_min": group["wdr"].min(),
                "wdr_max": group["wdr"].max(),
                **{
                    column: group[column].mean()
                    for column in (
                        "unsupported_share",
                        "physician_probability",
                        "mean_greedy_q",
                        "mean_logged_q",
                        "mean_return",
                        "overestimation",
                        "action_tv",
                        "agreement",
                        "wdr",
                    )
                },
            }
        )
    return pd.DataFrame(rows)


def _reference_line(references: dict[str, dict]) -> str:
    """Each reference's mortality, with its interval where it was sampled (else its survival)."""
    shown = []
    for name, result in references.items():
        low, high = result["mortality_ci"]
        if low == high:
            shown.append(f"{name} {percent(result['mortality'])} (survival {1 - result['mortality']:.3f})")
        else:
            shown.append(f"{name} {percent(result['mortality'])} [{percent(low)}, {percent(high)}]")
    return ", ".join(shown)


def render(
    config: PolicyQualityConfig,
    seeds: pd.DataFrame,
    curves: pd.DataFrame,
    context: ReportContext,
    command: str,
) -> str:
    """The report's markdown from the seeds' results table (its figures are drawn apart)."""
    summary = summarise(seeds)
    references, exact = context.references, context.exact
    physician = references["physician"]["mortality"]
    grid = summary[summary["knob"] == "default"]
    logged = "logged on ICU-Sepsis's MDP by its physicians' policy" if exact else "simulated"
    tables_from = made_by(command, context.data_command, "Its results tables, in [data/](data/), come from")
    lines = [
        f"# Policy quality on {context.world_title}: true mortality and why\n",
        f"Regenerate: `{command}`\n",
        *([f"{tables_from}\n"] if tables_from else []),
        f"One run of {config.patients:,} stays {logged} (seed {config.seed}); every policy trained on its train "
        f"split ({config.steps:,} gradient steps for the gradient learners; seeds {config.seeds}"
        + "".join(f", {algo}: seeds {seeds}" for algo, seeds in config.algo_seeds.items())
        + "".join(f"; {algo} with {settings}" for algo, settings in config.algo_configs.items())
        + f") and {context.world_description}. Mortality is the mean over seeds; `seeds` is their range; each seed's "
        f"95% {'interval (the point, where exact)' if exact else 'Wilson interval'} is in "
        f"[data/{SEEDS_TABLE}](data/{SEEDS_TABLE}). References{'' if exact else ' on the same patients'}: "
        f"{_reference_line(references)}.\n",
        "Diagnostics on the test split against the KNN physician policy: `unsupported` = share of test states "
        "whose greedy action has pi_b < 0.01; `pi_b(greedy)` = mean physician probability of the greedy action; "
        "`max-Q` / `logged Q` / `G` = mean Q of the greedy action, of the logged action, and the realised "
        "discounted return of the logged stays (all on the policy's own reward); `TV` = total variation between "
        "the greedy and the logged action histograms; `agree` = share of states where greedy = logged; `WDR` = "
        "the greedy policy's value on the outcome reward (+-15 at the end of the stay, gamma 0.99) estimated "
        "by WDR on the test split, Q-hat by FQE on train (mean over seeds, in brackets their range; each seed's "
        f"95% patient bootstrap interval in the seeds table), against the physicians' realised "
        f"{number(context.physician_value, 1)} there.\n",
        _findings(summary, seeds, physician, config, references if exact else None)
        + context.reward_model_lines,
        "## Every algorithm x reward, defaults\n",
        "![true mortality](figures/policy_quality_mortality.png)\n",
        _pivot(grid, seeds, physician, config.rollout_patients),
        "\n## Diagnostics (defaults)\n",
        "![diagnostics](figures/policy_quality_diagnostics.png)\n",
        _diagnostic_table(grid),
        "\n## Ablations: one knob away from a default\n",
        _ablation_table(summary, seeds, config),
    ]
    if not curves.empty:
        lines += [
            "\n## Along training (checkpoints)\n",
            f"Each checkpoint's greedy policy on {config.curve_patients:,} new patients (seed "
            f"{config.rollout_seed}).\n",
            "![along training](figures/policy_quality_training.png)\n",
            _curve_table(curves),
        ]
    return "\n".join(lines) + "\n"


def _seed_mortality(seeds: pd.DataFrame, variant: str) -> pd.Series:
    """A variant's true mortality by seed."""
    return seeds[seeds["variant"] == variant].set_index("seed")["mortality"]


def truth_patients(seeds: pd.DataFrame, variants: list[str], default: int) -> int | None:
    """The patients the variants' truths were sampled on (the binomial part of a verdict's
    interval): the most among their rows; None where every one is exact; `default` for a table
    stored before the rows said (every truth then a rollout on `default` patients)."""
    if "truth_patients" not in seeds:
        return default
    sampled = seeds.loc[seeds["variant"].isin(variants), "truth_patients"].dropna()
    return int(sampled.max()) if len(sampled) else None


def versus_physician(seeds: pd.DataFrame, variant: str, physician: float, patients: int) -> PairedDifference:
    """The variant's true mortality minus the physicians' on the same patients: its 95% interval is
    over the seeds plus both sides' binomial variance where the truth was sampled (`paired_difference`)."""
    sampled_on = truth_patients(seeds, [variant], patients)
    return paired_difference(_seed_mortality(seeds, variant).to_numpy(), physician, sampled_on)


def versus_variant(seeds: pd.DataFrame, variant: str, baseline: str, patients: int) -> PairedDifference:
    """variant - baseline in true mortality on the seeds both ran (same seeds, data and patients)."""
    patients = truth_patients(seeds, [variant, baseline], patients)
    mine, theirs = _seed_mortality(seeds, variant), _seed_mortality(seeds, baseline)
    shared = mine.index.intersection(theirs.index)
    if shared.empty:  # a seed ensemble (one policy of all seeds) against each of its seeds
        return paired_difference(np.full(len(theirs), mine.mean()), theirs.to_numpy(), patients)
    return paired_difference(mine[shared].to_numpy(), theirs[shared].to_numpy(), patients)


def _points(difference: PairedDifference) -> str:
    """A mortality difference in points with its interval, or why there is none."""
    mean = f"{100 * difference.mean:+.1f} points"
    if not np.isfinite(difference.low):
        return f"{mean} ({difference.n_seeds} seed{'s' if difference.n_seeds != 1 else ''}: no interval)"
    return f"{mean} [{100 * difference.low:+.1f}, {100 * difference.high:+.1f}]"


def _findings(
    summary: pd.DataFrame,
    seeds: pd.DataFrame,
    physician: float,
    config: PolicyQualityConfig,
    icu_references: dict[str, dict] | None = None,
) -> str:
    """What the numbers below say, computed from them: which variants the intervals put below or above
    the physicians, and what each knob did; a difference whose interval holds zero is inconclusive.
    On ICU-Sepsis (`icu_references`), also issue 24's goal for d3qn-ec on the preference reward."""
    patients = config.rollout_patients
    grid = summary[summary["knob"] == "default"]
    lowest = summary.sort_values("mortality").head(3)
    apart = {name: versus_physician(seeds, name, physician, patients).sign() for name in grid["variant"]}
    below = [name for name, side in apart.items() if side < 0]
    above = [name for name, side in apart.items() if side > 0]
    lines = [
        "## What the numbers say\n",
        "Against the physicians (the variant's seeds minus the physicians' mortality on the same patients, 95% "
        "interval over the seeds plus both sides' binomial variance where a truth was sampled; one seed gives "
        "no interval):\n",
        f"- Below the physicians' {percent(physician)}: {len(below)} of {len(grid)} default variants"
        + (f" ({', '.join(below)})" if below else "")
        + f"; above: {len(above)}"
        + (f" ({', '.join(above)})" if above else "")
        + f"; inconclusive: {len(grid) - len(below) - len(above)}.",
        "- Lowest means (not a ranking where the intervals overlap): "
        + ", ".join(f"{row['variant']} {percent(row['mortality'])}" for _, row in lowest.iterrows())
        + ".",
    ]
    for reward, group in grid.groupby("reward", sort=False):
        lines.append(
            f"- Reward `{reward}`: mean over algorithms {percent(group['mortality'].mean())}, lowest "
            f"{group.sort_values('mortality').iloc[0]['variant']} {percent(group['mortality'].min())}."
        )
    if len(grid) > 2:
        for column, label in (
            ("unsupported_share", "the unsupported share"),
            ("action_tv", "the distance (TV) to the physicians' actions"),
        ):
            correlation = grid[[column, "mortality"]].corr(method="spearman").iloc[0, 1]
            lines.append(
                f"- Across the {len(grid)} default variants, the Spearman correlation of {label} with true "
                f"mortality is {correlation:+.2f}."
            )
    if icu_references is not None:
        lines += _icu_goal_lines(summary, seeds, icu_references, patients)
    by_name, baselines = summary.set_index("variant"), config.baselines()
    for name, row in by_name[by_name["knob"] != "default"].iterrows():
        baseline = baselines[name]
        if baseline in by_name.index:
            difference = versus_variant(seeds, name, baseline, patients)
            verdict = {-1: "lower", 0: "inconclusive", 1: "higher"}[difference.sign()]
            lines.append(
                f"- {row['knob']} ({name} against {baseline}): {_points(difference)}, {verdict}; unsupported "
                f"share {percent(by_name.loc[baseline, 'unsupported_share'])} -> {percent(row['unsupported_share'])}."
            )
    return "\n".join(lines) + "\n"


def _reward_model_lines(run: RunFolder, rewards: set[str]) -> str:
    """How well each reward model the variants learn from predicts on val (fit-reward's metrics.json),
    against the majority label: a model no better than it gives its reward little to go on."""
    lines = []
    for method in sorted({REWARD_MODEL_OF[reward] for reward in rewards if reward in REWARD_MODEL_OF}):
        path = run.reward / method / "metrics.json"
        if not path.is_file():
            continue
        metrics = json.loads(path.read_text())
        if "val_log_loss" not in metrics or "majority_log_loss" not in metrics:
            continue
        beats = metrics["val_log_loss"] < metrics["majority_log_loss"]
        lines.append(
            f"- Reward model `{method}` on val: log-loss {metrics['val_log_loss']:.3f} against the majority "
            f"label's {metrics['majority_log_loss']:.3f}"
            + (f", AUC {metrics['val_auc']:.2f}" if metrics.get("val_auc") is not None else "")
            + (
                ": it beats the majority baseline."
                if beats
                else ": it does **not** beat the majority baseline, so the reward relabelled from it rests on "
                "little more than R_ep."
            )
        )
    return "\n".join(lines) + "\n" if lines else ""


GOAL_SURVIVAL = 0.82  # issue 24: what value iteration reaches on ICU-Sepsis when told the true states


def _icu_goal_lines(
    summary: pd.DataFrame, seeds: pd.DataFrame, references: dict[str, dict], patients: int
) -> list[str]:
    """Issue 24's goal on ICU-Sepsis: d3qn-ec on the preference reward survives GOAL_SURVIVAL or more
    (the mean over seeds; every seed's survival said), and no worse than on the hand reward."""
    survival = {name: 1 - result["mortality"] for name, result in references.items()}
    lines = [
        "- Survival (1 - mortality) of the references: "
        + ", ".join(f"{name} {value:.3f}" for name, value in survival.items())
        + "."
    ]
    by_name = summary.set_index("variant")
    if "d3qn-ec-preference" not in by_name.index:
        return lines
    ours = 1 - _seed_mortality(seeds, "d3qn-ec-preference")
    met = "met" if ours.mean() >= GOAL_SURVIVAL else "**missed**"
    lines.append(
        f"- Goal: d3qn-ec on the preference reward survives {GOAL_SURVIVAL} or more: {ours.mean():.3f} "
        f"(seeds {', '.join(f'{value:.3f}' for value in ours)}), {met}."
    )
    if "d3qn-ec-hand" in by_name.index:
        difference = versus_variant(seeds, "d3qn-ec-preference", "d3qn-ec-hand", patients)
        verdict = {-1: "better (lower mortality)", 0: "inconclusive", 1: "**worse**"}[difference.sign()]
        lines.append(
            f"- Goal: no worse than on the hand reward: d3qn-ec-preference minus d3qn-ec-hand in mortality "
            f"{_points(difference)}, {verdict}."
        )
    return lines


def _pivot(grid: pd.DataFrame, seeds: pd.DataFrame, physician: float, patients: int) -> str:
    rewards = list(dict.fromkeys(grid["reward"]))
    rows = []
    for algo, group in grid.groupby("algo", sort=False):
        cells = []
        for reward in rewards:
            match = group[group["reward"] == reward]
            if match.empty:
                cells.append(f"({algo} ignores the reward)" if algo in IGNORE_THE_REWARD else "")
                continue
            row = match.iloc[0]
            below = versus_physician(seeds, row["variant"], physician, patients).sign() < 0
            mark = "**" if below else ""
            cells.append(
                f"{mark}{percent(row['mortality'])}{mark} ({percent(row['seed_min'])}-"
                f"{percent(row['seed_max'])})"
            )
        rows.append([algo, *cells])
    return (
        markdown_table(["algo", *rewards], rows)
        + f"\n\nBold: below the physicians' {percent(physician)} by the 95% interval (What the numbers say). In "
        "brackets: the seeds' range.\n"
    )


DIAGNOSTIC_COLUMNS = (
    "mortality",
    "unsupported_share",
    "physician_probability",
    "mean_greedy_q",
    "mean_logged_q",
    "mean_return",
    "action_tv",
    "agreement",
    "wdr",
)
DIAGNOSTIC_HEADERS = (
    "true mortality",
    "unsupported",
    "pi_b(greedy)",
    "max-Q",
    "logged Q",
    "G",
    "TV",
    "agree",
    "WDR",
)


def _diagnostic_cells(row: pd.Series) -> list[str]:
    return [
        percent(row["mortality"]),
        percent(row["unsupported_share"]),
        number(row["physician_probability"], missing=""),
        number(row["mean_greedy_q"], 1, missing=""),
        number(row["mean_logged_q"], 1, missing=""),
        number(row["mean_return"], 1, missing=""),
        number(row["action_tv"], missing=""),
        number(row["agreement"], missing=""),
        f"{number(row['wdr'], 1)} ({number(row['wdr_min'], 1)} to {number(row['wdr_max'], 1)})"
        if np.isfinite(row["wdr"])
        else "",
    ]


def _diagnostic_table(summary: pd.DataFrame) -> str:
    rows = (
        [row["variant"], *_diagnostic_cells(row)] for _, row in summary.sort_values("mortality").iterrows()
    )
    return (
        markdown_table(["variant", *DIAGNOSTIC_HEADERS], rows, align="l" + "r" * len(DIAGNOSTIC_HEADERS))
        + "\n"
    )


def _ablation_table(summary: pd.DataFrame, seeds: pd.DataFrame, config: PolicyQualityConfig) -> str:
    """Each ablation beside the variant it is one knob away from (by default the grid's cell), the
    change with its paired 95% interval."""
    by_name, baselines = summary.set_index("variant"), config.baselines()
    rows = []
    for name, row in by_name[by_name["knob"] != "default"].iterrows():
        baseline = baselines[name]
        known = baseline in by_name.index
        default = by_name.loc[baseline, "mortality"] if known else np.nan
        change = _points(versus_variant(seeds, name, baseline, config.rollout_patients)) if known else ""
        rows.append(
            [name, row["knob"], percent(default, missing=""), percent(row["mortality"]), change]
            + [f"{percent(row['seed_min'])}-{percent(row['seed_max'])}", percent(row["unsupported_share"])]
            + [number(row["action_tv"], missing=""), number(row["overestimation"], 1, missing="")]
        )
    header = [
        "variant",
        "knob",
        "default's mortality",
        "mortality",
        "change [95%]",
        "seeds",
        "unsupported",
        "TV",
    ]
    return markdown_table([*header, "max-Q - G"], rows, align="ll" + "r" * 7) + "\n"


def _curve_table(curves: pd.DataFrame) -> str:
    table = (
        curves.groupby(["variant", "step"], sort=False)[
            ["mortality", "unsupported_share", "overestimation", "action_tv"]
        ]
        .mean()
        .reset_index()
    )
    rows = (
        [
            row["variant"],
            f"{int(row['step']):,}",
            percent(row["mortality"]),
            percent(row["unsupported_share"]),
        ]
        + [number(row["overestimation"], 1, missing=""), number(row["action_tv"], missing="")]
        for _, row in table.iterrows()
    )
    header = ["variant", "step", "true mortality", "unsupported", "max-Q - G", "TV"]
    return markdown_table(header, rows, align="lrrrrr") + "\n"


def _figures(
    summary: pd.DataFrame,
    seeds: pd.DataFrame,
    curves: pd.DataFrame,
    references: dict[str, dict],
    folder: Path,
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid = summary[summary["knob"] == "default"]
    rewards = list(dict.fromkeys(grid["reward"]))
    algos = list(dict.fromkeys(grid["algo"]))
    colours = dict(zip(rewards, plt.get_cmap("tab10").colors))
    figure, axis = plt.subplots(figsize=(8, 0.6 * len(algos) + 1.8))
    for offset, reward in enumerate(rewards):
        for row_index, algo in enumerate(algos):
            points = seeds[
                (seeds["knob"] == "default") & (seeds["algo"] == algo) & (seeds["reward"] == reward)
            ]
            if points.empty:
                continue
            y = row_index + (offset - (len(rewards) - 1) / 2) * 0.13
            axis.scatter(
                100 * points["mortality"],
                [y] * len(points),
                color=colours[reward],
                s=14,
                label=reward if row_index == 0 or algo in IGNORE_THE_REWARD else None,
            )
    for name, style in zip(references, ("-", "--", ":", "-.")):
        axis.axvline(
            100 * references[name]["mortality"],
            color="black",
            linestyle=style,
            linewidth=1,
            label=f"{name} {percent(references[name]['mortality'])}",
        )
    axis.set_yticks(range(len(algos)), algos)
    axis.invert_yaxis()
    axis.set_xlabel("true in-hospital mortality, % (one dot per seed)")
    handles, labels = axis.get_legend_handles_labels()
    unique = dict(zip(labels, handles))
    axis.legend(unique.values(), unique.keys(), fontsize=7, loc="lower right")
    axis.grid(alpha=0.3)
    figure.tight_layout()
    save_figure(folder / "policy_quality_mortality.png", figure)

    figure, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    physician = 100 * references["physician"]["mortality"]
    for axis, (column, label) in zip(
        axes,
        (
            ("unsupported_share", "unsupported greedy actions (pi_b < 0.01)"),
            ("overestimation", "mean max-Q minus realised return"),
            ("action_tv", "TV distance to the physicians' actions"),
        ),
    ):
        for reward in dict.fromkeys(seeds["reward"]):
            colour = colours.get(reward, "grey")
            for default, marker in ((True, "o"), (False, "x")):
                points = seeds[((seeds["knob"] == "default") == default) & (seeds["reward"] == reward)]
                axis.scatter(
                    points[column],
                    100 * points["mortality"],
                    color=colour,
                    s=14,
                    marker=marker,
                    label=f"{reward}{'' if default else ' (ablations)'}" if len(points) else None,
                )
        axis.axhline(physician, color="black", linewidth=1, label="physician")
        axis.set_xlabel(label)
        axis.set_ylabel("true mortality, %")
        axis.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    figure.tight_layout()
    save_figure(folder / "policy_quality_diagnostics.png", figure)

    if curves.empty:
        return
    figure, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    table = (
        curves.groupby(["variant", "step"], sort=False)[["mortality", "unsupported_share"]]
        .mean()
        .reset_index()
    )
    for name, group in table.groupby("variant", sort=False):
        axes[0].plot(group["step"], 100 * group["mortality"], marker="o", label=name)
        axes[1].plot(group["step"], group["unsupported_share"], marker="o", label=name)
    axes[0].axhline(physician, color="black", linewidth=1, label="physician (the report's patients)")
    axes[0].set_ylabel("true mortality, % (mean of seeds)")
    axes[1].set_ylabel("unsupported greedy actions")
    for axis in axes:
        axis.set_xlabel("gradient step")
        axis.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    figure.tight_layout()
    save_figure(folder / "policy_quality_training.png", figure)
