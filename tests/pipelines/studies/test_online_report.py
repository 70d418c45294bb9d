"""The online reports rendered from hand-made results tables: the paired verdicts, the paper's
numbers beside ours, the missing task named; and gathered from a run folder's curves."""

import pandas as pd
import pytest
from typer.testing import CliRunner

from cli.main import app
from pipelines.studies.online_report import FIGURE2, TABLE8, final_rewards, render, write_report


def hand_tables():
    """doorkey only: preference ends at 0.9 on every seed, ppo at 0.1 + seed / 100, rrd-unbiased at
    0.9 +- 0.1 (a tie within the seeds)."""
    rows, runs = [], []
    for seed in range(3):
        finals = {"preference": 0.9, "ppo": 0.1 + seed / 100, "rrd-unbiased": 0.9 + (seed - 1) / 10}
        for method, final in finals.items():
            for step, value in ((0, 0.0), (1000, final)):
                rows.append(("doorkey", method, seed, step, value, float(value > 0)))
            runs.append(("doorkey", method, seed, 1000.0 + seed, 5.0))
    curves = pd.DataFrame(rows, columns=["task", "method", "seed", "step", "episodic_reward", "success_rate"])
    return curves, pd.DataFrame(runs, columns=["task", "method", "seed", "steps_per_second", "wall_seconds"])


def test_final_rewards_and_their_mean_over_evaluations():
    final = final_rewards(hand_tables()[0]).set_index(["method", "seed"])
    assert final.loc[("ppo", 2), "episodic_reward"] == pytest.approx(0.12)
    assert final.loc[("ppo", 2), "mean_over_evaluations"] == pytest.approx(0.06)  # (0 + 0.12) / 2


def test_verdicts_come_from_paired_intervals_and_the_paper_sits_beside_ours():
    markdown, _ = render(TABLE8, *hand_tables(), "sepsis-rl study minigrid --from-table --out reports")
    lines = markdown.splitlines()
    assert lines[2] == "`sepsis-rl study minigrid --from-table --out reports`"
    above_ppo = next(line for line in lines if "Ours (preference) above PPO" in line)
    # differences 0.80, 0.79, 0.78: mean 0.79, interval well above zero
    assert "+0.790 [" in above_ppo and above_ppo.count("agrees") == 2
    above_rrd = next(line for line in lines if "Ours (preference) above RRD" in line)
    # differences +0.1, 0, -0.1: mean 0, the interval holds zero
    assert "+0.000 [" in above_rrd and "inconclusive" in above_rrd and "agrees" not in above_rrd
    assert (
        "- Of the paper's 2 claims judged here, at the last evaluation: 1 agrees, 1 inconclusive; "
        "averaged over the evaluations: 1 agrees, 1 inconclusive." in lines
    )
    paper_ppo = next(line for line in lines if line.startswith("| DoorKey (8x8) | PPO |"))
    assert "0.118 ± 0.096 (3.5M)" in paper_ppo and "0.110 ± 0.010" in paper_ppo
    assert "Not yet run: RedBlueDoors (8x8), SimpleCrossing (S11N5)" in markdown
    # every method succeeds on every seed of the hand table (reward > 0): learned, so no caveat
    assert (  # a tie, named as one
        "- DoorKey (8x8): the highest final episodic reward is Ours (preference)'s 0.900 (success 100%) and "
        "RRD (unbiased)'s 0.900 (success 100%)." in lines
    )


def test_the_seeds_each_method_ran_are_counted_not_assumed():
    curves, runs = hand_tables()
    assert "3 seeds of every method" in render(TABLE8, curves, runs, "cmd")[0]
    fewer = curves[~((curves["method"] == "ppo") & (curves["seed"] == 2))]
    assert "2 to 3 seeds a method" in render(TABLE8, fewer, runs, "cmd")[0]


def test_a_task_no_method_learned_is_said_to_be_untested():
    curves, runs = hand_tables()
    curves["success_rate"] = 0.2  # no method's seeds succeed half the time
    markdown, _ = render(TABLE8, curves, runs, "cmd")
    untested = "so the paper's claims on this task are not tested here (neither confirmed nor contradicted)"
    assert untested in markdown
    # the maze's reward, minus the final distance, ranks methods that never reach the goal
    assert untested not in render(FIGURE2, curves.assign(task="medium"), runs.assign(task="medium"), "cmd")[0]


def test_write_report_gathers_a_run_folder_then_renders_from_the_tables(tmp_path):
    curves, runs = hand_tables()
    for method, frame in curves.groupby("method"):
        folder = tmp_path / "run" / "minigrid" / "doorkey" / method
        folder.mkdir(parents=True)
        frame.drop(columns="task").assign(env="doorkey", train_success_rate=0.0).to_csv(
            folder / "curves.csv", index=False
        )
        speed = runs[runs["method"] == method][["seed", "steps_per_second", "wall_seconds"]]
        speed.to_csv(folder / "runs.csv", index=False)
    written = write_report(TABLE8, tmp_path / "run", tmp_path / "reports", "cmd")
    assert (tmp_path / "reports" / "minigrid" / "figures" / "table8.png").is_file()
    gathered = pd.read_csv(tmp_path / "reports" / "minigrid" / "data" / "curves.csv")
    assert len(gathered) == len(curves)
    first = written.read_text()
    (tmp_path / "run").rename(tmp_path / "gone")  # the committed tables alone rebuild the same report
    result = CliRunner().invoke(
        app, ["study", "minigrid", "--from-table", "--out", str(tmp_path / "reports")]
    )
    assert result.exit_code == 0, result.output
    assert written.read_text().splitlines()[3:] == first.splitlines()[3:]  # all but the command


def test_from_table_without_tables_is_one_line_exit_2(tmp_path):
    result = CliRunner().invoke(app, ["study", "minigrid", "--from-table", "--out", str(tmp_path)])
    assert result.exit_code == 2 and "curves.csv: missing" in result.output


def test_figure2_reads_the_maze_folders_and_judges_every_claim(tmp_path):
    curves, runs = hand_tables()
    names = {"preference": "preference", "ppo": "sac", "rrd-unbiased": "rrd-unbiased"}
    for ours, method in names.items():
        folder = tmp_path / "run" / "maze" / method
        folder.mkdir(parents=True)
        frame = curves[curves["method"] == ours].drop(columns="task").assign(maze="medium", method=method)
        frame.to_csv(folder / "curves.csv", index=False)
        speed = runs[runs["method"] == ours][["seed", "steps_per_second", "wall_seconds"]]
        speed.to_csv(folder / "runs.csv", index=False)
    markdown = write_report(FIGURE2, tmp_path / "run", tmp_path / "reports", "cmd").read_text()
    assert "| PointMaze (Medium) | Ours (preference) above SAC | 3 | +0.790 [" in markdown
    # the claims whose methods did not run are left out, not judged
    assert "above IRCR" not in markdown and "SAC with gamma-return above" not in markdown
