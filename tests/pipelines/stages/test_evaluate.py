"""`sepsis-rl evaluate` end to end on a small hand-made run folder, with stand-in policies: the report,
the pi_b cache, the forms, the paper's protocol and the CLI."""

import json
import warnings

import numpy as np
import pandas as pd
import pytest
from sklearn.neighbors import NearestNeighbors
from typer.testing import CliRunner

import pipelines.run.behaviour_cache as behaviour_cache
import pipelines.stages.evaluate as evaluate_stage
from cli.main import app
from pipelines.run.artifacts import RunFolder, write_json
from pipelines.stages.config import EvaluateConfig
from pipelines.stages.evaluate import group_by_seed, run_evaluate
from sepsis_rl.data.views import StepLayout
from sepsis_rl.errors import UserInputError
from sepsis_rl.evaluation.estimators import ESTIMATORS, OffPolicyTerms, wdr
from sepsis_rl.evaluation.fqe import FittedQEvaluation

SMALL = dict(
    behaviour={"n_neighbors": 40},
    fqe={"n_iterations": 9, "steps_per_iteration": 40, "hidden": 16},
    bootstrap=200,
    fqe_refits=2,
)


def trajectory_table(n_stays, seed):
    """The design's trajectory table: 3 state columns, 2..8 steps per stay, terminal and hand rewards."""
    rng = np.random.default_rng(seed)
    lengths = rng.integers(2, 9, size=n_stays)
    stay = np.repeat(np.arange(n_stays) + 1000 * seed, lengths)
    step = np.concatenate([np.arange(length) for length in lengths])
    states = rng.normal(size=(len(stay), 3)).astype(np.float32)
    died = np.repeat(rng.random(n_stays) < 0.3, lengths)
    done = np.r_[stay[1:] != stay[:-1], True]
    terminal = np.where(done, np.where(died, -15.0, 15.0), 0.0)
    return pd.DataFrame(
        {
            "icustayid": stay,
            "step": step,
            **{f"s_x{index}": states[:, index] for index in range(3)},
            "action": np.where(states[:, 0] > 0, 6, 0) + rng.integers(0, 2, size=len(stay)),
            "done": done,
            "died": died,
            "reward_terminal": terminal,
            "reward_hand": terminal + rng.normal(size=len(stay)),
        }
    )


class LinearPolicy:
    """Stand-in for a trained policy: Q(s, .) = s @ W."""

    n_actions = 25

    def __init__(self, seed):
        self.weights = np.random.default_rng(seed).normal(size=(3, 25))

    def q_values(self, states):
        return states @ self.weights

    def action_probabilities(self, states, temperature=1.0):
        q = self.q_values(states) / temperature
        q = np.exp(q - q.max(axis=1, keepdims=True))
        return q / q.sum(axis=1, keepdims=True)

    def greedy_action(self, states):
        return self.q_values(states).argmax(axis=1)


@pytest.fixture
def run_folder(tmp_path, monkeypatch):
    run = RunFolder(tmp_path / "run")
    run.data.mkdir(parents=True)
    trajectory_table(300, seed=1).to_parquet(run.split("train"))
    trajectory_table(60, seed=3).to_parquet(run.split("val"))
    trajectory_table(120, seed=2).to_parquet(run.split("test"))
    for name in ("linear-terminal-s0", "linear-terminal-s1", "other-hand-s3"):
        (run.policies / name).mkdir(parents=True)
    monkeypatch.setattr(
        evaluate_stage, "load_policy", lambda folder, device="cpu": LinearPolicy(int(folder.name[-1]))
    )
    return run


def test_evaluate_writes_a_report_that_the_steps_table_reproduces(run_folder):
    config = EvaluateConfig(policies=["linear-*", "other-hand-s3"], name="compare", **SMALL)
    summary = run_evaluate(config, run_folder, quiet=True)
    out = run_folder.eval / "compare"
    assert summary["report"] == str(out / "report.md")
    report = json.loads((out / "report.json").read_text())
    rows = {row["policy"]: row for row in report["rows"]}
    assert list(rows) == ["physician", "linear-terminal", "other-hand"]
    assert rows["linear-terminal"]["seeds"] == 2 and rows["linear-terminal"]["value_sd"] > 0
    physician = rows["physician"]
    assert physician["interval"][0] < physician["value"] < physician["interval"][1]
    assert 0 <= rows["other-hand"]["estimated_mortality"] <= 1

    steps = pd.read_parquet(out / "steps.parquet")
    test = pd.read_parquet(run_folder.split("test"))
    assert len(steps) == 3 * len(test)
    assert set(steps.columns) >= {
        "icustayid",
        "step",
        "action",
        "reward",
        "pi_b",
        "pi_e",
        "q_hat",
        "v_hat",
        "greedy_action",
    }
    # audit: the single-seed group's WDR is recomputed from its rows of steps.parquet alone
    one = steps.loc[steps["policy"] == "other-hand-s3"]
    layout = StepLayout.from_episode_ids(one["icustayid"].to_numpy())
    terms = OffPolicyTerms.from_rows(
        layout,
        one["reward"].to_numpy(),
        one["pi_e"].to_numpy(),
        one["pi_b"].to_numpy(),
        one["q_hat"].to_numpy(),
        one["v_hat"].to_numpy(),
    )
    assert wdr(terms)[0] == pytest.approx(rows["other-hand"]["estimators"]["wdr"]["value"])
    headline = ESTIMATORS[report["estimator"]]
    assert headline(terms)[0] == pytest.approx(rows["other-hand"]["value"])
    for figure in report["figures"]:
        assert (out / figure).read_bytes()[:4] == b"\x89PNG"
    markdown = (out / "report.md").read_text()
    assert "| linear-terminal | 2 |" in markdown and "figures/actions.png" in markdown
    assert "## Why: support, optimism, distance to the physicians" in markdown
    diagnostics = rows["linear-terminal"]["diagnostics"]
    assert 0 <= diagnostics["unsupported_share"] <= 1 and 0 <= diagnostics["action_tv"] <= 1
    assert (
        diagnostics["mean_greedy_q"] >= diagnostics["mean_logged_q"]
    )  # greedy is the argmax (no support filter)
    manifest = json.loads(run_folder.manifest.read_text())
    assert manifest["stages"][-1]["stage"] == "evaluate"


def test_hand_reward_and_wis_only(run_folder):
    config = EvaluateConfig(policies=["other-hand-s3"], eval_reward="hand", wdr=False, **SMALL)
    run_evaluate(config, run_folder, quiet=True)
    report = json.loads((run_folder.eval / "default" / "report.json").read_text())
    assert report["estimator"] == "wis" and report["eval_reward"] == "reward_hand"
    assert report["rows"][1]["value"] == pytest.approx(report["rows"][1]["wis"])


def test_evaluating_again_under_a_name_says_it_replaces_the_report(run_folder):
    config = EvaluateConfig(policies=["other-hand-s3"], name="again", wdr=False, **SMALL)
    with warnings.catch_warnings(record=True) as first:
        warnings.simplefilter("always")
        run_evaluate(config, run_folder, quiet=True)
    assert not [warning for warning in first if "replaces" in str(warning.message)]
    with pytest.warns(UserWarning, match=f"evaluate: replaces the report in {run_folder.eval / 'again'}"):
        run_evaluate(config, run_folder, quiet=True)


def test_group_by_seed(tmp_path):
    folders = [
        tmp_path / name for name in ("d3qn-ec-preference-s0", "d3qn-ec-preference-s12", "bc-hand", "x-s1")
    ]
    assert {group: len(members) for group, members in group_by_seed(folders).items()} == {
        "d3qn-ec-preference": 2,
        "bc-hand": 1,
        "x": 1,
    }


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda frame: frame.drop(columns="done"), "missing column(s) done"),
        (lambda frame: frame.iloc[::-1], "not sorted by (icustayid, step)"),
        (lambda frame: frame.assign(action=frame["action"] + 30), "not an integer in 0..24"),
        (lambda frame: frame.assign(reward_terminal=np.nan), "column reward_terminal, stay"),
    ],
)
def test_bad_test_split_is_one_line_naming_file_and_column(run_folder, change, message):
    change(pd.read_parquet(run_folder.split("test"))).to_parquet(run_folder.split("test"))
    with pytest.raises(UserInputError, match="test.parquet") as error:
        run_evaluate(EvaluateConfig(policies=[], **SMALL), run_folder, quiet=True)
    assert message in str(error.value)


def test_ground_truth_needs_simulated_data(run_folder):
    write_json(run_folder.manifest, {"stages": [{"stage": "preprocess", "config": {"input": "mimic.csv"}}]})
    with pytest.raises(UserInputError, match="came from mimic.csv, not the simulator"):
        run_evaluate(EvaluateConfig(ground_truth=True, **SMALL), run_folder, quiet=True)


def test_cli_turns_user_errors_into_one_line_and_exit_2(run_folder):
    result = CliRunner().invoke(
        app, ["evaluate", "--run", str(run_folder.root), "--policy", "missing-s0", "--quiet"]
    )
    assert result.exit_code == 2
    assert "--policy missing-s0: no policy folder" in result.output
    assert "Traceback" not in result.output


def test_cli_runs_with_a_config_file(run_folder, tmp_path):
    config_file = tmp_path / "evaluate.toml"
    config_file.write_text(
        "[evaluate]\nbootstrap = 50\n[evaluate.behaviour]\nn_neighbors = 40\n"
        "[evaluate.fqe]\nn_iterations = 9\nsteps_per_iteration = 20\nhidden = 8\n"
    )
    result = CliRunner().invoke(
        app,
        [
            "evaluate",
            "--run",
            str(run_folder.root),
            "--policy",
            "other-hand-s3",
            "--config",
            str(config_file),
            "--name",
            "cli",
            "--quiet",
        ],
    )
    assert result.exit_code == 0, result.output
    assert "report:" in result.output and (run_folder.eval / "cli" / "report.md").is_file()


def test_policy_trained_on_other_state_columns_is_refused(run_folder):
    write_json(
        run_folder.policies / "other-hand-s3" / "training.json", {"state_columns": ["s_x1", "s_x0", "s_x2"]}
    )
    with pytest.raises(UserInputError, match="--policy .*other-hand-s3: trained on state columns other than"):
        run_evaluate(EvaluateConfig(policies=["other-hand-s3"], **SMALL), run_folder, quiet=True)


def test_too_few_fqe_iterations_for_the_longest_stay_is_warned(run_folder):
    config = EvaluateConfig(
        policies=["other-hand-s3"], **{**SMALL, "fqe": {"n_iterations": 3, "steps_per_iteration": 5}}
    )
    run_evaluate(config, run_folder, quiet=True)
    report = json.loads((run_folder.eval / "default" / "report.json").read_text())
    assert any(
        "FQE ran 3 iterations but stays last up to 8 steps" in warning for warning in report["warnings"]
    )
    assert "FQE ran 3 iterations" in (run_folder.eval / "default" / "report.md").read_text()


def cache_files(run):
    return sorted(path.name for path in (run.eval / ".cache").glob("pi_b-*.npz"))


def test_physician_counts_are_cached_and_invalidated(run_folder, monkeypatch):
    config = EvaluateConfig(
        policies=["other-hand-s3"],
        wdr=False,
        **{**SMALL, "behaviour": {"n_neighbors": "auto", "n_neighbors_grid": [20, 40]}},
    )
    first = run_evaluate(config, run_folder, quiet=True)
    assert [name.split("-")[1] for name in cache_files(run_folder)] == ["test", "val"]
    report = json.loads((run_folder.eval / "default" / "report.json").read_text())
    assert report["behaviour"]["n_neighbors"] in (20, 40)
    assert set(report["behaviour"]["val_log_likelihood"]) == {"20", "40"}
    at_the_edge = report["behaviour"]["n_neighbors"] == 40
    assert at_the_edge == any("largest of the grid tried" in warning for warning in report["warnings"])

    def no_search(*args, **kwargs):
        raise AssertionError("the neighbour search ran again")

    # a hit: another evaluate of the same run does not search, and gives the same numbers
    monkeypatch.setattr(behaviour_cache.KNNBehaviourPolicy, "action_counts_by_k", no_search)
    assert run_evaluate(config, run_folder, quiet=True) == first
    # a changed transform or test table is a miss: the counts are searched again, the stale file replaced
    monkeypatch.undo()
    monkeypatch.setattr(
        evaluate_stage, "load_policy", lambda folder, device="cpu": LinearPolicy(int(folder.name[-1]))
    )
    # the stand-in policies record no data: only the cache reads this (not a real) transform, not the
    # policy check or the heatmaps' dose ranges
    monkeypatch.setattr(evaluate_stage, "require_policy_of_run", lambda folder, run: None)
    monkeypatch.setattr(evaluate_stage, "dose_ranges", lambda run: ([str(b) for b in range(5)],) * 2)
    before = cache_files(run_folder)
    write_json(run_folder.transform, {"changed": True})
    searched = []
    original = behaviour_cache.KNNBehaviourPolicy.action_counts_by_k

    def counting_search(self, states, ks, progress=None):
        searched.append(len(states))
        return original(self, states, ks, progress)

    monkeypatch.setattr(behaviour_cache.KNNBehaviourPolicy, "action_counts_by_k", counting_search)
    run_evaluate(config, run_folder, quiet=True)
    assert (
        len(searched) == 2
        and len(cache_files(run_folder)) == 2
        and set(cache_files(run_folder)).isdisjoint(before)
    )
    test = pd.read_parquet(run_folder.split("test"))
    test.assign(s_x0=test["s_x0"] + 0.5).to_parquet(run_folder.split("test"))
    searched.clear()
    run_evaluate(config, run_folder, quiet=True)
    assert searched == [len(test)]  # only the test split changed


def test_forms_clipping_and_the_headline(run_folder):
    greedy = EvaluateConfig(
        policies=["other-hand-s3"], policy_form="greedy", clip_stays=True, headline="wdr", **SMALL
    )
    run_evaluate(greedy, run_folder, quiet=True)
    report = json.loads((run_folder.eval / "default" / "report.json").read_text())
    row = report["rows"][1]
    assert report["form"] == "greedy" and report["clip_stays"] == 15.0
    assert set(row["estimators"]) == {"wis", "per_horizon_wis", "wdr", "dr", "dm"}
    assert all(
        abs(values["value"]) <= 15 for values in row["estimators"].values() if values["value"] is not None
    )
    # a greedy policy few logged stays follow: tiny ESS, so no ranking
    assert row["small_ess"] and report["headline"].startswith("Cannot tell")
    assert "softer form" in report["headline"]
    markdown = (run_folder.eval / "default" / "report.md").read_text()
    assert "**Headline.** Cannot tell" in markdown and "greedy" in markdown
    steps = pd.read_parquet(run_folder.eval / "default" / "steps.parquet")
    assert set(steps["pi_e"].unique()) <= {0.0, 1.0}  # one-hot


def test_paper_protocol_reads_the_trained_reward_and_clips(run_folder):
    relabelled = pd.read_parquet(run_folder.split("test")).assign(
        reward_preference=lambda frame: frame["reward_terminal"] * 3
    )
    run_folder.relabelled.mkdir(parents=True)
    relabelled.to_parquet(run_folder.split("test", relabelled=True))
    write_json(
        run_folder.policies / "other-hand-s3" / "training.json", {"reward_column": "reward_preference"}
    )
    config = EvaluateConfig(policies=["other-hand-s3"], protocol="paper", **SMALL)
    run_evaluate(config, run_folder, quiet=True)
    train = pd.read_parquet(run_folder.split("train"))
    row = json.loads((run_folder.eval / "default" / "report.json").read_text())["rows"][1]
    # recomputed by hand: pi_b = shares of 300 neighbours (0 -> 0.001), softmax(Q), own Q, reward x 3, clipped
    test = pd.read_parquet(run_folder.split("test"))
    columns = ["s_x0", "s_x1", "s_x2"]
    neighbours = (
        NearestNeighbors(algorithm="brute")
        .fit(train[columns].to_numpy(np.float32))
        .kneighbors(test[columns].to_numpy(np.float32), 300, return_distance=False)
    )
    shares = (train["action"].to_numpy()[neighbours] == test["action"].to_numpy()[:, None]).mean(axis=1)
    policy = LinearPolicy(3)
    states = test[columns].to_numpy(np.float32)
    q, pi_e = policy.q_values(states), policy.action_probabilities(states)
    rows = np.arange(len(test))
    logged = test["action"].to_numpy()
    terms = OffPolicyTerms.from_rows(
        StepLayout.from_episode_ids(test["icustayid"].to_numpy()),
        3 * test["reward_terminal"].to_numpy(),
        pi_e[rows, logged],
        np.where(shares == 0, 0.001, shares),
        q[rows, logged],
        (pi_e * q).sum(axis=1),
    )
    assert row["paper_wdr"] == pytest.approx(wdr(terms, clip=15.0)[0])
    assert "paper's WDR" in (run_folder.eval / "default" / "report.md").read_text()


def test_cli_form_and_knn_flags(run_folder):
    result = CliRunner().invoke(
        app,
        [
            "evaluate",
            "--run",
            str(run_folder.root),
            "--policy",
            "other-hand-s3",
            "--policy-form",
            "softmax",
            "--temperature",
            "3",
            "--n-neighbors",
            "30",
            "--no-wdr",
            "--mortality-map",
            "bins",
            "--bootstrap",
            "20",
            "--quiet",
        ],
    )
    assert result.exit_code == 0, result.output
    report = json.loads((run_folder.eval / "default" / "report.json").read_text())
    assert report["form"] == "softmax (T = 3)" and report["behaviour"]["n_neighbors"] == 30
    assert report["mortality_map"] == "bins" and "headline:" in result.output
    for flags, message in (
        (["--n-neighbors", "many"], "--n-neighbors: must be auto or a whole number"),
        (["--policy-form", "boltzmann"], "--policy-form"),
        (["--mixture-eps", "2"], "--mixture-eps"),
    ):
        result = CliRunner().invoke(app, ["evaluate", "--run", str(run_folder.root), "--quiet", *flags])
        assert result.exit_code == 2 and message in result.output and "Traceback" not in result.output


@pytest.mark.slow  # three evaluates
def test_fqe_fits_are_cached_and_refits_widen_the_model_based_intervals(run_folder, monkeypatch):
    fits = []
    original = FittedQEvaluation.fit

    def counting_fit(self, states, actions, rewards, done, policy_probabilities, members, progress=None):
        fits.extend(member.seed for member in members)
        return original(self, states, actions, rewards, done, policy_probabilities, members, progress)

    monkeypatch.setattr(FittedQEvaluation, "fit", counting_fit)
    quick = {
        "fqe": {"n_iterations": 9, "steps_per_iteration": 5, "hidden": 8},
        "bootstrap": 50,
        "fqe_refits": 2,
    }
    config = EvaluateConfig(policies=["other-hand-s3"], name="refits", **{**SMALL, **quick})
    run_evaluate(config, run_folder, quiet=True)
    assert fits == [0, 1, 2]  # the fit on all training stays, then two refits on resampled stays
    assert len(list((run_folder.eval / ".cache").glob("fqe-*.npz"))) == 3

    # a hit: another report of the same policy and form fits nothing, and gives the same point estimates
    fits.clear()
    run_evaluate(config.model_copy(update={"fqe_refits": 0, "name": "no-refits"}), run_folder, quiet=True)
    assert fits == []
    reports = {
        name: json.loads((run_folder.eval / name / "report.json").read_text())
        for name in ("refits", "no-refits")
    }
    # what each report paid for: three fits made, then one read from the cache
    timing = {name: json.loads((run_folder.eval / name / "timing.json").read_text()) for name in reports}
    assert timing["refits"]["fqe_fits"] == {"fitted": 3, "cached": 0}
    assert timing["no-refits"]["fqe_fits"] == {"fitted": 0, "cached": 1}
    phases = timing["refits"]["seconds"]
    assert set(phases) == {"physician", "fqe", "paper_protocol", "ground_truth", "other", "total"}
    assert phases["fqe"] > 0 and phases["total"] == pytest.approx(sum(phases.values()) - phases["total"])
    widened, narrow = (reports[name]["rows"][1]["estimators"] for name in ("refits", "no-refits"))
    for name in ("wdr", "dr", "dm"):  # the model's error widens the interval around the same estimate
        assert widened[name]["value"] == narrow[name]["value"]
        assert widened[name]["interval"][0] < narrow[name]["interval"][0]
        assert widened[name]["interval"][1] > narrow[name]["interval"][1]
    assert widened["wis"] == narrow["wis"]  # no Q-model, nothing to widen

    # a changed training table is a miss: every fit again, the stale files replaced
    train = pd.read_parquet(run_folder.split("train"))
    train.assign(s_x1=train["s_x1"] + 0.5).to_parquet(run_folder.split("train"))
    run_evaluate(config, run_folder, quiet=True)
    assert fits == [0, 1, 2]
    assert len(list((run_folder.eval / ".cache").glob("fqe-*.npz"))) == 3


@pytest.mark.slow  # four evaluates
def test_policies_evaluated_together_give_the_numbers_each_gets_alone(run_folder, monkeypatch):
    stacks = []
    original = FittedQEvaluation.fit

    def counting_fit(self, states, actions, rewards, done, policy_probabilities, members, progress=None):
        stacks.append(len(members))
        return original(self, states, actions, rewards, done, policy_probabilities, members, progress)

    monkeypatch.setattr(FittedQEvaluation, "fit", counting_fit)
    names = ["linear-terminal-s0", "linear-terminal-s1", "other-hand-s3"]

    def evaluated(policies, name):
        for cached in (run_folder.eval / ".cache").glob("fqe-*.npz"):
            cached.unlink()  # every fit made here, none read from the other evaluations
        run_evaluate(EvaluateConfig(policies=policies, name=name, **SMALL), run_folder, quiet=True)
        report = json.loads((run_folder.eval / name / "report.json").read_text())
        steps = pd.read_parquet(run_folder.eval / name / "steps.parquet")
        return report["rows"][1:], steps

    alone = {name: evaluated([name], name) for name in names}
    assert stacks == [3, 3, 3]  # each policy alone: its fit and two refits stacked
    rows, steps = evaluated(names, "together")
    assert stacks[3:] == [9]  # three policies x (1 + 2 refits) in one stack
    for name in names:
        alone_rows, alone_steps = alone[name]
        columns = ["pi_e", "q_hat", "v_hat", "greedy_action"]
        together = steps[steps["policy"] == name][columns].reset_index(drop=True)
        pd.testing.assert_frame_equal(together, alone_steps[columns], check_exact=True)
        row = next(row for row in rows if any(folder.endswith(name) for folder in row["folders"]))
        seed = [folder.endswith(name) for folder in row["folders"]].index(True)
        for estimator, summary in alone_rows[0]["estimators"].items():
            assert row["estimators"][estimator]["per_seed"][seed] == summary["per_seed"][0]
    # a row of one folder is the whole row it has alone: intervals on the same resamples, the verdict
    assert rows[-1] == alone["other-hand-s3"][0][0]


def test_one_test_stay_gives_no_verdict(run_folder):
    trajectory_table(1, seed=2).to_parquet(run_folder.split("test"))
    config = EvaluateConfig(
        policies=["other-hand-s3"], wdr=False, behaviour={"n_neighbors": 40}, bootstrap=20
    )
    run_evaluate(config, run_folder, quiet=True)
    report = json.loads((run_folder.eval / "default" / "report.json").read_text())
    policy = report["rows"][1]
    assert policy["interval"][0] == policy["interval"][1]  # every resample is the one stay
    assert policy["verdict"] == {
        "comparison": "cannot tell",
        "rule": "test stays",
        "reason": "1 test stays; an interval needs at least 30",
    }
    assert report["headline"].startswith("Cannot tell") and "than the physicians" not in report["headline"]
    assert report["headline"].endswith(
        "What would help: more test stays (at least 30: more patients, or a larger `test_fraction`)."
    )
    assert any("The test split has 1 stays" in warning for warning in report["warnings"])


def test_impossible_values_are_flagged_and_the_figure_reads_the_reports_map(run_folder, monkeypatch):
    """Every estimate made impossible by a narrow feasible range; a stand-in ground truth; the
    mortality figure's marks against the report's numbers."""
    monkeypatch.setattr(evaluate_stage, "feasible_return_range", lambda rewards, layout, gamma: (-0.01, 0.01))
    monkeypatch.setattr(evaluate_stage, "_ground_truth_source", lambda run: None)

    def ground_truth(rows, *arguments):
        for row in rows:
            row.truth = evaluate_stage.GroundTruth(0.175, [0.129, 0.234], 1.0)

    monkeypatch.setattr(evaluate_stage, "_add_ground_truth", ground_truth)
    plot, drawn = evaluate_stage.mortality_curve_plot, []

    def kept_plot(*arguments):
        drawn.append(plot(*arguments))
        return drawn[-1]

    monkeypatch.setattr(evaluate_stage, "mortality_curve_plot", kept_plot)
    config = EvaluateConfig(
        policies=["other-hand-s3"], wdr=False, ground_truth=True, behaviour={"n_neighbors": 40}, bootstrap=50
    )
    run_evaluate(config, run_folder, quiet=True)
    out = run_folder.eval / "default"
    report = json.loads((out / "report.json").read_text())
    physician, policy = report["rows"]
    assert report["feasible_return_range"] == [-0.01, 0.01]
    assert policy["outside_feasible_range"] and policy["estimators"]["wis"]["outside_feasible_range"]
    assert not physician["outside_feasible_range"]  # the observed value is never flagged
    assert "outside the possible returns [-0.01, 0.01]" in policy["verdict"]["reason"]
    assert report["headline"].startswith("Cannot tell")
    mortality_warning = next(
        warning for warning in report["warnings"] if warning.startswith("**other-hand**: wis")
    )
    assert "estimated mortality" in mortality_warning and "map read outside the data" in mortality_warning
    markdown = (out / "report.md").read_text()
    assert f"| other-hand | 1 | {policy['value']:.2f} (impossible) |" in markdown
    assert "(read at an impossible value)" in markdown
    assert "17.5% [12.9%, 23.4%]" in markdown  # the true mortality with its interval
    legend = [text.get_text() for text in drawn[0].axes[0].get_legend().get_texts()]
    assert legend[2:] == [
        f"physician: {physician['value']:.2f} -> {physician['estimated_mortality']:.1%}",
        f"other-hand: {policy['value']:.2f} -> {policy['estimated_mortality']:.1%} (impossible value)",
    ]
