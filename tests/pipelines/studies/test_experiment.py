"""The experiment grid: its cells and keys by hand, the executors' failures and retries, the CLI's
one-line errors, and (slow) a tiny grid end to end that resumes and reports, locally and on Ray."""

import json
import math
import os
import shutil
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from typer.testing import CliRunner

from cli.main import app
from pipelines.run.artifacts import RunFolder
from pipelines.stages.config import EvaluateConfig, TrainPolicyConfig
from pipelines.stages.evaluate import EVALUATE_PHASES, run_evaluate
from pipelines.stages.train_policy import run_train_policy
from pipelines.studies.executors import ExecutionConfig, LocalExecutor, make_executor
from pipelines.studies.experiment import (
    Block,
    ExperimentConfig,
    GridPlan,
    grid_cells,
    grid_timing,
    run_experiment,
)
from pipelines.studies.paper_report import write_paper_report
from sepsis_rl.data.schema import DIED_COLUMN, STAY_COLUMN
from sepsis_rl.errors import UserInputError


def _config(**changes) -> ExperimentConfig:
    values = dict(
        seeds=[0, 1],
        blocks=[
            Block(name="figure3", algos=["d3qn-ec"], rewards=["preference", "hand"], curves=["d3qn-ec-hand"]),
            Block(name="table1", algos=["d3qn-ec"], rewards=["preference"], noise=[0, 3]),
        ],
    )
    return ExperimentConfig(**{**values, **changes})


def test_cells_are_each_block_product_once_with_ids_ending_in_the_seed():
    cells = {cell.id: cell for cell in grid_cells(_config())}
    # preference at n = 0 is in both blocks; hand needs no reward setting; n = 3 only in table1
    assert sorted(cells) == [
        "d3qn-ec-hand-s0",
        "d3qn-ec-hand-s1",
        "terminal-n0-eta0.3-0.7/d3qn-ec-preference-s0",
        "terminal-n0-eta0.3-0.7/d3qn-ec-preference-s1",
        "terminal-n3-eta0.3-0.7/d3qn-ec-preference-s0",
        "terminal-n3-eta0.3-0.7/d3qn-ec-preference-s1",
    ]
    assert cells["terminal-n0-eta0.3-0.7/d3qn-ec-preference-s0"].blocks == ["figure3", "table1"]
    assert cells["terminal-n3-eta0.3-0.7/d3qn-ec-preference-s1"].blocks == ["table1"]
    assert cells["d3qn-ec-hand-s1"].setting is None and cells["d3qn-ec-hand-s1"].curve
    assert not cells["terminal-n0-eta0.3-0.7/d3qn-ec-preference-s0"].curve


def test_each_setting_fits_only_the_reward_models_its_cells_need(tmp_path):
    config = _config(
        blocks=[
            Block(name="a", algos=["bc"], rewards=["preference-norm", "rrd-biased"]),
            Block(name="b", algos=["bc"], rewards=["ircr"], noise=[1]),
        ]
    )
    plan = GridPlan(config, tmp_path, 1)
    assert {key: job.methods for key, job in plan.settings.items()} == {
        "terminal-n0-eta0.3-0.7": ["preference", "rrd-biased"],
        "terminal-n1-eta0.3-0.7": ["rrd-unbiased"],  # ircr needs R_ep only; relabel needs one model
    }


def test_a_key_changes_with_what_the_cell_depends_on_and_only_that(tmp_path):
    def keys(config):
        plan = GridPlan(config, tmp_path, 1)
        return {cell.id: plan.cell_key(cell) for cell in plan.cells}

    base = keys(_config())
    longer = keys(_config(steps=1000))
    assert all(base[cell] != longer[cell] for cell in base)
    reward = keys(_config(fit_reward={"steps": 10}))
    changed = {cell for cell in base if base[cell] != reward[cell]}
    assert changed == {cell for cell in base if "preference" in cell}  # the hand cells use no reward model
    mu = keys(_config(algo_configs={"d3qn-ec": {"mu": 0.3}}))
    assert all(base[cell] != mu[cell] for cell in base)


def test_a_training_key_changes_with_the_training_and_not_with_the_evaluation(tmp_path):
    def keys(config):
        plan = GridPlan(config, tmp_path, 1)
        return {cell.id: (plan.cell_key(cell), plan.train_key(cell)) for cell in plan.cells}

    base = keys(_config())
    evaluated = keys(_config(evaluate={"bootstrap": 70}))
    assert all(base[cell][0] != evaluated[cell][0] and base[cell][1] == evaluated[cell][1] for cell in base)
    longer = keys(_config(steps=1000))
    assert all(base[cell][1] != longer[cell][1] for cell in base)


def test_an_algorithm_s_own_steps_win_over_the_grid_s(tmp_path):
    config = _config(
        steps=500,
        algo_configs={"mb-ppo": {"steps": 30}},
        blocks=[Block(name="figure3", algos=["d3qn", "mb-ppo", "tabular-q"], rewards=["hand"])],
    )
    plan = GridPlan(config, tmp_path, 1)
    steps = {cell.algo: plan.train_config([cell]).steps for cell in plan.cells}
    assert steps == {"d3qn": 500, "mb-ppo": 30, "tabular-q": None}  # tabular-q has no gradient steps


def test_grid_errors_name_the_key():
    with pytest.raises(Exception, match="algos"):
        _config(blocks=[Block(name="x", algos=["nope"], rewards=["hand"])])
    with pytest.raises(Exception, match="preprocess.input"):
        _config(preprocess={"input": "cohort.parquet"})
    with pytest.raises(Exception, match="algo_configs"):
        _config(algo_configs={"nope": {}})


def test_dry_run_lists_every_cell_and_writes_nothing(tmp_path):
    run = RunFolder(tmp_path / "run")
    summary = run_experiment(_config(), run, LocalExecutor(), dry_run=True)
    assert summary["preprocess"] == "to run"
    assert summary["d3qn-ec-hand"] == "to run (seeds 0, 1)"
    assert summary["terminal-n3-eta0.3-0.7/d3qn-ec-preference"] == "to run (seeds 0, 1)"
    assert summary["cells"] == "6 (0 done, 6 to run)"
    assert "reward setting terminal-n3-eta0.3-0.7" in summary
    assert not run.root.exists()
    only = run_experiment(_config(), run, LocalExecutor(), only="*-hand-s1", dry_run=True)
    assert only["cells"] == "1 (0 done, 1 to run)"
    with pytest.raises(UserInputError, match="--only"):
        run_experiment(_config(), run, LocalExecutor(), only="*-s7", dry_run=True)


def test_a_group_is_one_job_of_its_seeds_for_a_gradient_learner_and_one_per_seed_otherwise(tmp_path):
    config = _config(
        seeds=[0, 1, 2], blocks=[Block(name="figure3", algos=["d3qn-ec", "tabular-q"], rewards=["hand"])]
    )
    plan = GridPlan(config, tmp_path, 1)
    jobs = plan.group_jobs(plan.cells)
    assert [(job.train.algo, job.train.seeds) for job in jobs] == [
        ("d3qn-ec", [0, 1, 2]),
        ("tabular-q", [0]),
        ("tabular-q", [1]),
        ("tabular-q", [2]),
    ]
    assert [cell.id for cell in jobs[0].cells] == ["d3qn-ec-hand-s0", "d3qn-ec-hand-s1", "d3qn-ec-hand-s2"]
    assert jobs[0].keys == [plan.cell_key(cell) for cell in jobs[0].cells]
    assert jobs[0].report_name == "d3qn-ec-hand-s0-1-2"
    assert not jobs[0].evaluate.pool_seeds  # a report row per seed


def test_a_group_with_finished_seeds_runs_only_its_missing_ones(tmp_path):
    config = _config(seeds=[0, 1, 2], blocks=[Block(name="figure3", algos=["d3qn-ec"], rewards=["hand"])])
    run = RunFolder(tmp_path / "run")
    plan = GridPlan(config, run.root, 1)
    for cell in plan.cells[:2]:  # seeds 0 and 1 stored, as a group killed before seed 2's result
        path = run.root / "experiment" / "cells" / f"{cell.id}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"key": plan.cell_key(cell), "status": "ok", "result": {}}))
    summary = run_experiment(config, run, LocalExecutor(), dry_run=True)
    assert summary["d3qn-ec-hand"] == "seeds 0, 1 done, 2 to run"
    assert summary["cells"] == "3 (2 done, 1 to run)"


def _fitted_setting(plan: GridPlan, setting_id: str, rewards: dict[str, list[float]]) -> None:
    """A reward setting as fit_setting leaves it: its stage stored with its key, and its relabelled
    splits holding these values of each learned reward column."""
    root = plan.root
    stage = root / "experiment" / "stages" / f"{setting_id}.json"
    stage.parent.mkdir(parents=True, exist_ok=True)
    stage.write_text(json.dumps({"key": plan.settings[setting_id].key}))
    relabelled = root / "settings" / setting_id / "data" / "relabelled"
    relabelled.mkdir(parents=True, exist_ok=True)
    for split in ("train", "val", "test"):
        frame = pd.DataFrame({f"reward_{name}": values for name, values in rewards.items()})
        frame.to_parquet(relabelled / f"{split}.parquet")


def test_a_cell_whose_setting_gives_the_same_reward_has_the_earlier_setting_s_cell_as_twin(tmp_path):
    etas = [(0.3, 0.7), (0.2, 0.8), (0.1, 0.9), (0.4, 0.6)]
    config = _config(blocks=[Block(name="table7", algos=["d3qn-ec"], rewards=["preference"], etas=etas)])
    plan = GridPlan(config, tmp_path, 1)
    _fitted_setting(plan, "terminal-n0-eta0.3-0.7", {"preference": [1.0, -2.0, 0.5]})
    _fitted_setting(plan, "terminal-n0-eta0.2-0.8", {"preference": [1.0, -2.0, 0.5]})  # the same values
    _fitted_setting(plan, "terminal-n0-eta0.1-0.9", {"preference": [1.0, -2.0, 0.5000001]})  # one differs
    # (0.4, 0.6): not fitted, so not compared, whatever its files hold
    _fitted_setting(plan, "terminal-n0-eta0.4-0.6", {"preference": [1.0, -2.0, 0.5]})
    (tmp_path / "experiment" / "stages" / "terminal-n0-eta0.4-0.6.json").unlink()
    twins = plan.twins(tmp_path)
    assert {cell: twin.id for cell, twin in twins.items()} == {
        "terminal-n0-eta0.2-0.8/d3qn-ec-preference-s0": "terminal-n0-eta0.3-0.7/d3qn-ec-preference-s0",
        "terminal-n0-eta0.2-0.8/d3qn-ec-preference-s1": "terminal-n0-eta0.3-0.7/d3qn-ec-preference-s1",
    }
    # a setting refitted with another key is stale: no longer compared
    stage = tmp_path / "experiment" / "stages" / "terminal-n0-eta0.2-0.8.json"
    stage.write_text(json.dumps({"key": "older"}))
    assert plan.twins(tmp_path) == {}
    # a dry run names the copies and counts them apart
    _fitted_setting(plan, "terminal-n0-eta0.2-0.8", {"preference": [1.0, -2.0, 0.5]})
    summary = run_experiment(config, RunFolder(tmp_path), LocalExecutor(), dry_run=True)
    assert summary["terminal-n0-eta0.2-0.8/d3qn-ec-preference"] == (
        "the same reward as terminal-n0-eta0.3-0.7/d3qn-ec-preference: seeds 0, 1 to copy from it"
    )
    assert summary["cells"] == "8 (0 done, 6 to run, 2 to copy from a twin)"


def test_without_ray_the_ray_executor_says_how_to_install_it(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray then fails
    with pytest.raises(UserInputError, match=r'pip install -e "\.\[ray\]"'):
        make_executor(ExecutionConfig(executor="ray"))
    grid = tmp_path / "grid.toml"
    grid.write_text('[[blocks]]\nname = "x"\nalgos = ["bc"]\nrewards = ["hand"]\n')
    result = CliRunner().invoke(
        app, ["experiment", str(grid), "--executor", "ray", "--run", str(tmp_path / "r")]
    )
    assert result.exit_code == 2
    assert result.output.strip().splitlines() == [
        'error: --executor ray: Ray is not installed; install it with `pip install -e ".[ray]"`'
    ]


def test_experiment_file_is_short_for_experiment_run_file(tmp_path):
    grid = tmp_path / "grid.toml"
    grid.write_text('seeds = [0, 1]\n[[blocks]]\nname = "x"\nalgos = ["bc"]\nrewards = ["hand"]\n')
    for command in (["experiment", str(grid)], ["experiment", "run", str(grid)]):
        result = CliRunner().invoke(app, [*command, "--dry-run", "--run", str(tmp_path / "r")])
        assert result.exit_code == 0, result.output
        assert result.output.splitlines() == [
            "preprocess: to run",
            "bc-hand: to run (seeds 0, 1)",
            "cells: 2 (0 done, 2 to run)",
        ]


def test_cli_errors_are_one_line(tmp_path):
    grid = tmp_path / "grid.toml"
    grid.write_text('steps = 0\n[[blocks]]\nname = "x"\nalgos = ["bc"]\nrewards = ["hand"]\n')
    result = CliRunner().invoke(app, ["experiment", str(grid), "--dry-run"])
    assert result.exit_code == 2 and result.output.count("\n") == 1 and "steps" in result.output
    result = CliRunner().invoke(app, ["experiment", "report", str(tmp_path / "nothing")])
    assert result.exit_code == 2 and "results.parquet" in result.output
    grid.write_text('[[blocks]]\nname = "x"\nalgos = ["bc"]\nrewards = ["hand"]\n')
    result = CliRunner().invoke(app, ["experiment", str(grid), "--address", "auto"])
    assert result.exit_code == 2 and "address" in result.output
    for flags in (["--threads", "0"], ["--executor", "ray", "--threads", "1"]):
        result = CliRunner().invoke(app, ["experiment", str(grid), "--dry-run", *flags])
        assert result.exit_code == 2 and result.output.count("\n") == 1 and "threads" in result.output


def test_a_job_s_threads_are_the_cores_over_the_workers_unless_given(monkeypatch):
    monkeypatch.setattr(os, "cpu_count", lambda: 8)
    assert [LocalExecutor(workers).threads_per_job for workers in (1, 3, 8, 16)] == [8, 2, 1, 1]
    assert LocalExecutor(workers=1, threads=1).threads_per_job == 1  # one core left to other work
    assert make_executor(ExecutionConfig(workers=2, threads=3)).threads_per_job == 3


@pytest.mark.slow
def test_local_pool_reports_a_failing_job_and_retries_a_dead_worker():
    outcomes = dict(LocalExecutor(workers=2).map(math.sqrt, [4.0, -1.0, 9.0]))
    assert (outcomes[4.0].value, outcomes[9.0].value) == (2.0, 3.0)
    assert outcomes[-1.0].error.startswith("ValueError: math domain error")
    (job, outcome), *_ = LocalExecutor(workers=1, retries=1).map(os._exit, [3])
    assert outcome.error == "worker process died (2 tries)"


TINY = dict(
    preprocess={"patients": 200},
    fit_reward={"steps": 20, "eval_every": 10},
    steps=60,
    seeds=[0],
    curve_patients=20,
    algo_configs={"d3qn-ec": {"checkpoint_every": 30, "n_clusters": 10, "compile": "off"}},
    evaluate={
        "ground_truth": True,
        "ground_truth_patients": 30,
        "bootstrap": 20,
        "fqe_refits": 0,
        "protocol": "paper",
        "headline": "wdr",
        "fqe": {"n_iterations": 18, "steps_per_iteration": 5},
        "behaviour": {"n_neighbors_grid": [10, 25]},
    },
)


@pytest.mark.slow
@pytest.mark.long
def test_a_tiny_grid_runs_resumes_after_a_lost_cell_and_reports(tmp_path):
    config = _config(**TINY)
    run = RunFolder(tmp_path / "run")
    summary = run_experiment(config, run, LocalExecutor(workers=2), quiet=True)
    assert summary["failed"] == 0, summary
    results = pd.read_parquet(run.root / "experiment" / "results.parquet")
    assert len(results) == 3 and (results["status"] == "ok").all()
    assert results["true_mortality"].between(0, 1).all() and results["wdr"].notna().all()
    assert (results["wdr_low"] <= results["wdr_high"]).all() and (results["ess"] > 0).all()
    curves = pd.read_parquet(run.root / "experiment" / "curves.parquet")
    assert set(curves["cell"]) == {"d3qn-ec-hand-s0"} and set(curves["step"]) == {30, 60}
    # the n = 3 setting saw noised returns; n = 0 did not
    setting = json.loads(
        (run.root / "settings/terminal-n3-eta0.3-0.7/reward/preference/config.json").read_text()
    )
    assert setting["noise"] == 3.0

    weights = run.root / "policies" / "d3qn-ec-hand-s0" / "weights.pt"
    before = weights.stat().st_mtime_ns
    lost = run.root / "experiment" / "cells" / "terminal-n3-eta0.3-0.7" / "d3qn-ec-preference-s0.json"
    lost.unlink()  # as if the worker had been killed before it stored its result
    again = run_experiment(config, run, LocalExecutor(workers=1), quiet=True)
    assert again["cells"] == "3 (2 already finished and skipped, 1 run)"
    assert weights.stat().st_mtime_ns == before
    assert len(pd.read_parquet(run.root / "experiment" / "results.parquet")) == 3

    out = tmp_path / "paper"
    write_paper_report(run.root, out)
    # the report reads only the copy it makes; on the terminal +-15, noise of 3 moves no label
    assert {"results.parquet", "curves.parquet", "grid.json", "cohort.json"} <= {
        path.name for path in (out / "data").iterdir()
    }
    learned = pd.read_parquet(out / "data" / "results.parquet").query("setting != 'logged'")
    assert (learned["labels_changed"] == 0).all() and (learned["label_stays"] > 0).all()
    assert (learned["preset"] == "product").all()  # the grid's preset, which the report splits rows by
    report = (out / "README.md").read_text()
    for section in (
        "Figure 3",
        "Table 1",
        "Table 6",
        "Table 7",
        "Figure 4",
        "Figure 6",
        "Figure 7",
        "was cut",
    ):
        assert section in report
    assert {
        "figure4_actions.png",
        "figure4_heatmaps.png",
        "figure6_mortality.png",
        "figure7_training.png",
    } <= {path.name for path in (out / "figures").iterdir()}
    # Figure 6's curve is of every test stay, each counted once, its deaths those of the test split
    cohort = json.loads((out / "data" / "cohort.json").read_text())
    curve = cohort["mortality_curve"]
    assert sum(curve["patients"]) == cohort["test_stays"]
    test = pd.read_parquet(run.split("test")).groupby(STAY_COLUMN)[DIED_COLUMN].first()
    assert sum(curve["deaths"]) == int(test.sum())


@pytest.mark.slow
@pytest.mark.long  # two reward fits and a group end to end: about 30 s, apart from `make test`
def test_a_setting_with_the_same_reward_copies_its_twin_s_results_without_training(tmp_path):
    # on the terminal +-15 every stay is good or bad at (0.3, 0.7) and at (0.2, 0.8) alike
    block = Block(name="table7", algos=["d3qn-ec"], rewards=["preference"], etas=[(0.2, 0.8), (0.3, 0.7)])
    config = _config(**{**TINY, "blocks": [block]})
    run = RunFolder(tmp_path / "run")
    summary = run_experiment(config, run, LocalExecutor(workers=1), quiet=True)
    assert summary["failed"] == 0, summary
    # the first setting met is (0.2, 0.8): its cell runs and (0.3, 0.7)'s copies it
    assert (
        summary["cells"]
        == "2 (0 already finished and skipped, 1 run, 1 copied from a twin with the same reward)"
    )
    assert summary["groups"] == "1 run"
    assert not (run.root / "settings" / "terminal-n0-eta0.3-0.7" / "policies").exists()
    results = pd.read_parquet(run.root / "experiment" / "results.parquet").set_index("setting")
    copy, twin = results.loc["terminal-n0-eta0.3-0.7"], results.loc["terminal-n0-eta0.2-0.8"]
    assert copy["same_as"] == "terminal-n0-eta0.2-0.8/d3qn-ec-preference-s0" and pd.isna(twin["same_as"])
    for column in ("wdr", "true_mortality", "greedy_true_mortality", "paper_wdr", "ess"):
        assert copy[column] == twin[column]
    assert twin["labels_changed"] == 0 and copy["wall_seconds"] == 0
    timing = grid_timing(config, run.root).set_index("name")
    assert timing.loc["terminal-n0-eta0.3-0.7/d3qn-ec-preference-s0", "same_as"] == (
        "terminal-n0-eta0.2-0.8/d3qn-ec-preference"
    )
    assert timing.loc["terminal-n0-eta0.3-0.7/d3qn-ec-preference-s0", "wall_seconds"] == 0
    assert timing.loc["terminal-n0-eta0.2-0.8/d3qn-ec-preference-s0", "wall_seconds"] > 0
    again = run_experiment(config, run, LocalExecutor(workers=1), quiet=True)
    assert again["cells"] == "2 (2 already finished and skipped, 0 run)"


GROUP = {
    **TINY,
    "seeds": [0, 1, 2],
    "evaluate": {**TINY["evaluate"], "fqe_refits": 2},  # the refits' fits too
    "blocks": [Block(name="figure3", algos=["d3qn-ec"], rewards=["hand"])],
}
# a seed's numbers in its group's report against its report alone: FQE may fit the group's
# policies in one stacked network, whose float32 sums differ from a fit alone in the last digits
ALONE_RTOL, ALONE_ATOL = 1e-4, 1e-5


@pytest.fixture(scope="module")
def group_run(tmp_path_factory) -> RunFolder:
    """A grid of one group: d3qn-ec on the hand reward, seeds 0, 1, 2."""
    run = RunFolder(tmp_path_factory.mktemp("group") / "run")
    summary = run_experiment(_config(**GROUP), run, LocalExecutor(workers=1), quiet=True)
    assert summary["failed"] == 0, summary
    assert summary["groups"] == "1 run"
    return run


@pytest.mark.slow
@pytest.mark.long  # a seed group trained and evaluated end to end: about 20 s, apart from `make test`
def test_a_group_trains_as_train_policy_of_its_seeds_and_evaluates_each_seed_as_alone(group_run, tmp_path):
    # a copy without the run's caches: FQE and the physician are fitted again for each seed alone
    run = RunFolder(tmp_path / "alone")
    shutil.copytree(group_run.root, run.root, symlinks=True, ignore=shutil.ignore_patterns(".cache"))
    torch.set_num_threads(1)  # as in the pool's workers
    run_train_policy(
        TrainPolicyConfig(
            algo="d3qn-ec",
            reward="hand",
            seeds=[0, 1, 2],
            steps=GROUP["steps"],
            device="cpu",
            algo_config=GROUP["algo_configs"]["d3qn-ec"],
            name="reference",
        ),
        run,
        quiet=True,
    )
    results = pd.read_parquet(group_run.root / "experiment" / "results.parquet").set_index("seed")
    assert sorted(results.index) == [0, 1, 2] and (results["status"] == "ok").all()
    for seed in (0, 1, 2):
        grouped = torch.load(run.policies / f"d3qn-ec-hand-s{seed}" / "weights.pt", weights_only=True)
        reference = torch.load(run.policies / f"reference-s{seed}" / "weights.pt", weights_only=True)
        assert grouped.keys() == reference.keys()
        assert all(torch.equal(grouped[name], reference[name]) for name in grouped), seed

        evaluate = EvaluateConfig(
            **GROUP["evaluate"], device="cpu", policies=[f"d3qn-ec-hand-s{seed}"], name=f"alone-s{seed}"
        )
        run_evaluate(evaluate, run, quiet=True)
        physician, alone = json.loads((run.eval / f"alone-s{seed}" / "report.json").read_text())["rows"]
        wdr = alone["estimators"]["wdr"]
        expected = {
            "wdr": wdr["value"],
            "wdr_low": wdr["interval"][0],
            "wdr_high": wdr["interval"][1],
            "ess": wdr["ess"],
            "estimated_mortality": alone["estimated_mortality"],
            "paper_wdr": alone["paper_wdr"],
            "physician_wdr": physician["value"],
        }
        found = results.loc[seed, list(expected)].to_numpy(dtype=float)
        np.testing.assert_allclose(found, list(expected.values()), rtol=ALONE_RTOL, atol=ALONE_ATOL)
        # the closed loop: the same patients and draws, so the same deaths
        assert results.loc[seed, "true_mortality"] == alone["true_mortality"]
        steps = pd.read_parquet(run.eval / f"alone-s{seed}" / "steps.parquet")
        assert results.loc[seed, "greedy_action_counts"].tolist() == (
            np.bincount(steps["greedy_action"], minlength=25).tolist()
        )


@pytest.mark.slow
@pytest.mark.long  # a seed group trained and evaluated end to end: about 20 s, apart from `make test`
def test_a_killed_group_trains_and_evaluates_only_its_missing_seed(group_run, tmp_path):
    run = RunFolder(tmp_path / "run")
    shutil.copytree(group_run.root, run.root, symlinks=True)
    cells = run.root / "experiment" / "cells"
    # as if the group's worker had been killed after storing seeds 0 and 2, seed 1 not yet trained
    (cells / "d3qn-ec-hand-s1.json").unlink()
    (run.root / "experiment" / "trained" / "d3qn-ec-hand-s1.json").unlink()
    weights = {seed: run.policies / f"d3qn-ec-hand-s{seed}" / "weights.pt" for seed in (0, 1, 2)}
    before = {seed: path.stat().st_mtime_ns for seed, path in weights.items()}
    summary = run_experiment(_config(**GROUP), run, LocalExecutor(workers=1), quiet=True)
    assert summary["cells"] == "3 (2 already finished and skipped, 1 run)"
    assert summary["groups"] == "1 run" and summary["failed"] == 0
    after = {seed: path.stat().st_mtime_ns for seed, path in weights.items()}
    assert (after[0], after[2]) == (before[0], before[2]) and after[1] != before[1]
    evaluated = json.loads((run.eval / "d3qn-ec-hand-s1" / "report.json").read_text())["rows"]
    assert [row["folders"] for row in evaluated[1:]] == [[str(run.policies / "d3qn-ec-hand-s1")]]
    results = pd.read_parquet(run.root / "experiment" / "results.parquet")
    assert sorted(results["seed"]) == [0, 1, 2] and (results["status"] == "ok").all()
    # the group's time: each sitting's train-policy and evaluate once, whatever its seeds
    sittings = [json.loads((cells / f"d3qn-ec-hand-s{seed}.json").read_text())["timing"] for seed in (0, 1)]
    assert [sitting["group_seeds"] for sitting in sittings] == [3, 1]
    timing = grid_timing(_config(**GROUP), run.root).set_index("name")
    group = timing.loc["d3qn-ec-hand"]
    assert group["done"] and group["seeds"] == 3 and group["threads"] == LocalExecutor(1).threads_per_job
    assert group["train_seconds"] == pytest.approx(sum(sitting["train_seconds"] for sitting in sittings))
    assert group["evaluate_seconds"] == pytest.approx(
        sum(sitting["evaluate_seconds"] for sitting in sittings)
    )
    assert (timing.loc[["preprocess", "physician"], "wall_seconds"] > 0).all()
    # the first sitting fitted every FQE fit; the count of those read from the cache adds up
    assert sittings[0]["fqe_fits_cached"] == 0
    assert group["fqe_fits_cached"] == sum(sitting["fqe_fits_cached"] for sitting in sittings)
    # evaluate's phases split its time (what is left, loading the policies, lies outside them)
    phases = [group[f"evaluate_{phase}_seconds"] for phase in EVALUATE_PHASES]
    assert min(phases) >= 0 and group["evaluate_fqe_seconds"] > 0
    assert sum(phases) <= group["evaluate_seconds"]


@pytest.mark.slow
@pytest.mark.long  # a seed evaluated again end to end: about 15 s, apart from `make test`
def test_a_group_cut_off_in_its_evaluation_evaluates_again_without_training_again(group_run, tmp_path):
    run = RunFolder(tmp_path / "run")
    shutil.copytree(group_run.root, run.root, symlinks=True)
    cell = run.root / "experiment" / "cells" / "d3qn-ec-hand-s1.json"
    stored = json.loads(cell.read_text())["result"]
    cell.unlink()  # its policy trained and recorded, its result not yet stored
    folder = run.policies / "d3qn-ec-hand-s1"
    before = {path.name: path.stat().st_mtime_ns for path in folder.iterdir()}
    summary = run_experiment(_config(**GROUP), run, LocalExecutor(workers=1), quiet=True)
    assert summary["cells"] == "3 (2 already finished and skipped, 1 run)" and summary["failed"] == 0
    assert {path.name: path.stat().st_mtime_ns for path in folder.iterdir()} == before
    again = json.loads(cell.read_text())["result"]
    assert again["true_mortality"] == stored["true_mortality"]
    np.testing.assert_allclose(again["wdr"], stored["wdr"], rtol=ALONE_RTOL, atol=ALONE_ATOL)
    # a folder changed since it was trained (a train-policy by hand) is not the grid's: trained again
    cell.unlink()
    curve = folder / "curve.csv"
    trained_curve = curve.read_text()
    curve.write_text(trained_curve + "\n")
    run_experiment(_config(**GROUP), run, LocalExecutor(workers=1), quiet=True)
    assert (folder / "weights.pt").stat().st_mtime_ns != before["weights.pt"]
    assert curve.read_text() == trained_curve


@pytest.mark.slow
@pytest.mark.long  # a group trained again from its checkpoint, twice: about 40 s, apart from `make test`
def test_a_group_cut_off_in_its_training_resumes_its_own_checkpoint_only(group_run, tmp_path):
    run = RunFolder(tmp_path / "run")
    shutil.copytree(group_run.root, run.root, symlinks=True)
    weights = {seed: run.policies / f"d3qn-ec-hand-s{seed}" / "weights.pt" for seed in (0, 1, 2)}
    trained = {seed: torch.load(path, weights_only=True) for seed, path in weights.items()}
    checkpoint = run.policies / ".checkpoints" / "d3qn-ec-hand-s0-1-2.pt"
    state = torch.load(checkpoint, weights_only=True)
    assert state["step"] == 30  # of 60: the group's last checkpoint
    # a mark in the metrics it has summed since its last curve row: a training resumed from it
    # writes another curve than the uninterrupted one, the same weights
    trained_curve = (run.policies / "d3qn-ec-hand-s0" / "curve.csv").read_text()
    metric = next(iter(state["window"]))
    state["window"][metric] = state["window"][metric] + 1000.0

    def cut_off_in_training(record: str | None) -> str:
        """As if the group's worker died after its checkpoint at step 30; its curve after a rerun."""
        for seed in (0, 1, 2):
            (run.root / "experiment" / "cells" / f"d3qn-ec-hand-s{seed}.json").unlink()
            (run.root / "experiment" / "trained" / f"d3qn-ec-hand-s{seed}.json").unlink()
        torch.save(state, checkpoint)
        if record is not None:
            (run.root / "experiment" / "training" / "d3qn-ec-hand-s0-1-2.json").write_text(record)
        planned = run_experiment(_config(**GROUP), run, LocalExecutor(workers=1), dry_run=True)
        assert planned.get("training of d3qn-ec-hand-s0-1-2") == (
            "resumes from its checkpoint at step 30" if record is None else None
        )
        summary = run_experiment(_config(**GROUP), run, LocalExecutor(workers=1), quiet=True)
        assert summary["groups"] == "1 run" and summary["failed"] == 0, summary
        for seed, path in weights.items():  # a resumed fit takes the steps an uninterrupted one takes
            resumed = torch.load(path, weights_only=True)
            assert all(torch.equal(resumed[name], trained[seed][name]) for name in trained[seed]), seed
        return (run.policies / "d3qn-ec-hand-s0" / "curve.csv").read_text()

    assert cut_off_in_training(record=None) != trained_curve  # its record is the grid's: resumed
    # a record of another training (other data or settings upstream): the checkpoint is not its own
    assert cut_off_in_training(record='{"key": "another training"}') == trained_curve


def _kill_first_cell(killed: list[int], stop: threading.Event) -> None:
    """SIGKILL the first Ray worker seen running a group (its process title is `ray::run_group`)."""
    while not stop.is_set() and not killed:
        for pid in filter(str.isdigit, os.listdir("/proc")):
            try:
                title = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0]
            except OSError:
                continue
            if title.startswith(b"ray::run_group"):
                os.kill(int(pid), signal.SIGKILL)
                killed.append(int(pid))
                return
        time.sleep(0.05)


@pytest.mark.slow
@pytest.mark.long
def test_ray_retries_a_killed_worker_and_resumes(tmp_path):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        grid = {
            **TINY,
            "seeds": [0, 1],
            "blocks": [Block(name="figure3", algos=["d3qn-ec"], rewards=["hand"])],
        }
        config = _config(**grid)
        run = RunFolder(tmp_path / "run")
        killed, stop = [], threading.Event()
        killer = threading.Thread(target=_kill_first_cell, args=(killed, stop))
        killer.start()
        executor = make_executor(ExecutionConfig(executor="ray", retries=2))
        try:
            summary = run_experiment(config, run, executor, quiet=True)
        finally:
            stop.set()
            killer.join()
        assert killed, "no Ray worker ran a cell"
        assert summary["failed"] == 0, summary  # the killed cell ran again
        results = pd.read_parquet(run.root / "experiment" / "results.parquet")
        assert len(results) == 2 and (results["status"] == "ok").all()
        again = run_experiment(config, run, executor, quiet=True)
        assert again["cells"] == "2 (2 already finished and skipped, 0 run)"
    finally:
        ray.shutdown()
