"""The experiment benchmark's sections from hand-made timing tables: the sums against issue 20's
goals, the groups left estimated from measured ones, and the scaling ratios."""

from __future__ import annotations

import pandas as pd

from tests.benchmarks.benchmark_scripts import load_script

benchmark = load_script("experiment.py", "experiment_benchmark")

SETTING = "terminal-n0-eta0.3-0.7"


def group(name, algo, reward, seeds, done, train=None, evaluate=None, curves=None, blocks="figure3"):
    wall = None if train is None else train + evaluate + curves
    return {
        "kind": "group", "name": name, "algo": algo, "reward": reward, "blocks": blocks, "seeds": seeds,
        "done": done, "threads": 1 if done else None, "train_seconds": train, "evaluate_seconds": evaluate,
        "curve_seconds": curves, "wall_seconds": wall, "workers": 1,
    }  # fmt: skip


TIMING = pd.DataFrame(
    [
        {"kind": "stage", "name": "preprocess", "done": True, "wall_seconds": 10.0, "workers": 1},
        {"kind": "stage", "name": "physician", "done": True, "wall_seconds": 100.0, "workers": 1},
        {"kind": "setting", "name": SETTING, "done": True, "wall_seconds": 200.0, "workers": 1},
        {
            "kind": "setting",
            "name": "terminal-n1-eta0.3-0.7",
            "done": False,
            "wall_seconds": None,
            "workers": 1,
        },
        group(f"{SETTING}/d3qn-ec-preference", "d3qn-ec", "preference", 10, True, 300.0, 150.0, 30.0),
        group("tabular-q-hand-s0", "tabular-q", "hand", 1, True, 20.0, 40.0, 0.0),
        group("tabular-q-hand-s1", "tabular-q", "hand", 1, False),
        group("d3qn-hand", "d3qn", "hand", 10, False),
        group(
            "terminal-n1-eta0.3-0.7/d3qn-ec-preference", "d3qn-ec", "preference", 10, False, blocks="table1"
        ),
    ]
)


def test_the_paper_section_sums_what_ran_against_the_goals_and_estimates_what_is_left():
    text = benchmark.render_paper(TIMING, "`command`", "Machine.")
    # (a) = preprocess 10 + search 100 + its setting 200 + its group 480 = 790 s
    assert "(a) d3qn-ec on the preference reward, 10 seeds, shared stages included: 13.2 minutes " in text
    assert "(goal 8: missed by 5.2 minutes)" in text
    assert "train 62%, evaluate 31%, curve 6%" in text
    # (b): the shared stages and the two Figure 3 groups run, 310 + 480 + 60 = 850 s, no verdict
    # while two of its groups have not run
    assert "(b) Figure 3's learners, 2 of its 4 groups run: 14.2 minutes so far; the groups 540 s" in text
    assert "(train 59%, evaluate 35%, curve 6%), about 14.2 minutes with 1 worker(s)" in text
    assert "no verdict until its other 2 groups have run (goal 40 minutes)" in text
    # (c): 3 of 4 stages, 2 of 5 groups; left: tabular-q s1 at 60 s and the second d3qn-ec group at
    # 480 s (1 of a learner not measured: d3qn)
    assert "2 of 5 groups and 3 of 4 shared stages run, 14.2 minutes measured one after another" in text
    assert "the 3 groups left would take about 9 more minutes" in text
    assert "about 23 minutes in all with 1 worker(s)" in text
    assert "(1 of them of a learner not yet measured, not counted)" in text
    assert "1 reward settings are still to fit" in text
    assert "| tabular-q-hand-s0 | 1 | 1 | 20 | 40 | 0 | 60 | ? |" in text  # no count of cached fits
    assert "read" not in text.split("Against issue 20")[1]  # no group known to have read cached fits


def test_a_group_rerun_on_cached_fqe_fits_is_flagged_and_never_replaces_a_fresh_time():
    ours = f"{SETTING}/d3qn-ec-preference"
    kept = TIMING.assign(fqe_fits_cached=None)
    kept.loc[kept["name"] == "tabular-q-hand-s0", "fqe_fits_cached"] = 0
    collected = kept.copy()
    # ours rerun on its cached fits (shorter), tabular-q s0 rerun fresh (longer), d3qn run for the first time
    collected.loc[collected["name"] == ours, ["evaluate_seconds", "wall_seconds", "fqe_fits_cached"]] = [
        10.0, 340.0, 50,
    ]  # fmt: skip
    collected.loc[collected["name"] == "tabular-q-hand-s0", ["train_seconds", "wall_seconds"]] = [80.0, 120.0]
    d3qn = collected["name"] == "d3qn-hand"
    collected.loc[d3qn, ["done", "train_seconds", "evaluate_seconds"]] = [True, 1.0, 2.0]
    collected.loc[d3qn, ["curve_seconds", "wall_seconds", "fqe_fits_cached"]] = [0.0, 3.0, 0]
    merged = benchmark.keep_fresh_timings(kept, collected)
    assert list(merged.columns) == list(collected.columns)
    merged = merged.set_index("name")
    assert merged.loc[ours, "wall_seconds"] == 480.0 and pd.isna(merged.loc[ours, "fqe_fits_cached"])
    assert merged.loc["tabular-q-hand-s0", "wall_seconds"] == 120.0  # a fresh time replaces a kept one
    assert merged.loc["d3qn-hand", "wall_seconds"] == 3.0 and merged.loc["d3qn-hand", "done"]

    phases = {"physician": 1.0, "fqe": 2.0, "paper_protocol": 1.0, "ground_truth": 5.0, "other": 1.0}
    for phase, seconds in phases.items():  # ours' evaluate of 10 s by phase
        collected.loc[collected["name"] == ours, f"evaluate_{phase}_seconds"] = seconds
    text = benchmark.render_paper(collected, "`command`", "Machine.")
    assert f"| {ours} | 10 | 1 | 300 | 10 | 30 | 340 | 50 |" in text
    # (a) splits its evaluate by phase; (b) too, over the one of its groups that stored the phases
    shares = "physician 10%, fqe 20%, paper protocol 10%, ground truth 50%, other 10%"
    assert f"evaluate by phase: {shares}" in text
    assert f"evaluate by phase, over the 1 of these 3 groups that stored it: {shares}" in text
    assert "(1 of these groups read 50 FQE fits from the cache: a fresh run takes longer)." in text


def test_collecting_a_run_folder_that_lacks_a_measured_stage_or_group_keeps_its_measurement():
    kept = TIMING.copy()
    collected = TIMING.copy()  # a new run folder: nothing run yet
    collected["done"] = False
    collected["wall_seconds"] = None
    merged = benchmark.keep_fresh_timings(kept, collected).set_index("name")
    assert merged.loc["physician", "wall_seconds"] == 100.0 and merged.loc["physician", "done"]
    assert merged.loc[SETTING, "wall_seconds"] == 200.0
    assert merged.loc["tabular-q-hand-s0", "wall_seconds"] == 60.0
    assert not merged.loc["terminal-n1-eta0.3-0.7", "done"]  # never measured: still not run
    # a stage the new folder did run replaces the kept time
    collected.loc[collected["name"] == "physician", ["done", "wall_seconds"]] = [True, 90.0]
    merged = benchmark.keep_fresh_timings(kept, collected).set_index("name")
    assert merged.loc["physician", "wall_seconds"] == 90.0


def test_b_is_missed_before_every_group_has_run_once_the_groups_run_exceed_the_goal():
    slow = TIMING.copy()
    ours = slow["name"] == f"{SETTING}/d3qn-ec-preference"
    slow.loc[ours, ["train_seconds", "wall_seconds"]] = [2520.0, 2700.0]  # its group 2,700 s
    text = benchmark.render_paper(slow, "`command`", "Machine.")
    # 310 s of shared stages + 2700 + 60 s of groups on 1 worker = 3070 s = 51.2 minutes
    assert "the goal (40 minutes) is missed by 11.2 minutes already, before its other 2 groups." in text
    assert "no verdict until" not in text


def test_with_every_group_of_figure3_run_b_gets_a_verdict_on_the_workers_wall_clock():
    done = TIMING.copy()
    done.loc[done["name"].isin(["tabular-q-hand-s1", "d3qn-hand"]), ["done", "train_seconds"]] = [True, 300.0]
    done.loc[done["name"].isin(["tabular-q-hand-s1", "d3qn-hand"]), ["evaluate_seconds", "curve_seconds"]] = (
        0.0
    )
    done.loc[done["name"].isin(["tabular-q-hand-s1", "d3qn-hand"]), "wall_seconds"] = 300.0
    done["workers"] = 2
    text = benchmark.render_paper(done, "`command`", "Machine.")
    # 310 s of shared stages + (480 + 60 + 300 + 300) / 2 workers = 880 s
    assert "(b) Figure 3's learners, 4 of its 4 groups run: 14.7 minutes (goal 40: met)" in text


def test_the_scaling_section_gives_the_cost_per_step_and_the_ratios():
    table = pd.DataFrame(
        [
            {"what": "train", "seeds": 1, "steps": 1000, "compile": "on", "wall_seconds": 10.0},
            {"what": "train", "seeds": 1, "steps": 3000, "compile": "on", "wall_seconds": 14.0},
            {"what": "train", "seeds": 10, "steps": 1000, "compile": "on", "wall_seconds": 20.0},
            {"what": "train", "seeds": 10, "steps": 3000, "compile": "on", "wall_seconds": 30.0},
            {"what": "evaluate", "seeds": 1, "steps": 3000, "compile": "on", "wall_seconds": 40.0,
             "threads": 2, "fqe": "24 x 300 steps, 4 refits per policy", "ground_truth_patients": 2000},
            {"what": "evaluate", "seeds": 10, "steps": 3000, "compile": "on", "wall_seconds": 130.0,
             "threads": 2, "fqe": "24 x 300 steps, 4 refits per policy", "ground_truth_patients": 2000},
        ]
    )  # fmt: skip
    text = benchmark.render_scaling(table, "`command`", "Machine.")
    # 1 seed: (14 - 10) / 2000 = 2 ms a step, fixed 14 - 6 = 8 s, at 70,000 steps (8 + 140) / 60
    assert "| 1 | 10.0 | 14.0 | 2.00 | 8.0 | 2.5 |" in text
    assert "| 10 | 20.0 | 30.0 | 5.00 | 15.0 | 6.1 |" in text
    assert "train, 10 seeds against 1: 2.50x per step (goal: at most 2.5x: met)" in text
    assert "against 1: 130 s against 40 s, 3.25x (goal: at most 3x: missed)" in text
    assert "compiled" in text


def test_the_executors_section_compares_each_executor_with_the_local_pool():
    common = {"seeds": 3, "workers": 2, "glob": "d3qn*-hand-s*", "load_start": 0.5, "load_end": 1.0}
    table = pd.DataFrame(
        [
            {"executor": "local", "cells": 30, "wall_seconds": 100.0, "start_seconds": 4.0, "job_seconds": -0.0005, **common},
            {"executor": "ray", "cells": 30, "wall_seconds": 75.0, "start_seconds": 3.0, "job_seconds": 0.0005, **common},
        ]
    )  # fmt: skip
    text = benchmark.render_executors(table, "`command`", "Machine.")
    assert "| local | 30 | 100.0 | 1080 | 1.00 |" in text and "| ray | 30 | 75.0 | 1440 | 0.75 |" in text
    assert "| local | 4.00 | below the start's noise |" in text and "| ray | 3.00 | 0.5 |" in text
    assert "cells `d3qn*-hand-s*` (learners on the hand reward, 3 seeds), the shared stages made once" in text
    assert "before, 2 workers" in text


def test_a_copied_group_costs_nothing_and_measures_no_learner():
    copy = {
        **group(
            "terminal-n0-eta0.2-0.8/d3qn-ec-preference", "d3qn-ec", "preference", 10, True, 0.0, 0.0, 0.0
        ),
        "blocks": "table7",
        "same_as": f"{SETTING}/d3qn-ec-preference",
    }
    text = benchmark.render_paper(pd.concat([TIMING, pd.DataFrame([copy])], ignore_index=True), "`c`", "M.")
    assert (
        f"| terminal-n0-eta0.2-0.8/d3qn-ec-preference (copies {SETTING}/d3qn-ec-preference: the same reward) "
        "| 10 | 1 | 0 | 0 | 0 | 0 |"
    ) in text
    # (c): 3 of 6 groups, the copy's 0 s among them; the d3qn-ec group left is still estimated at
    # the measured one's 480 s, not at the mean with the copy's 0 s
    assert "3 of 6 groups and 3 of 4 shared stages run, 14.2 minutes measured one after another" in text
    assert "(1 of them copied from a twin setting's, no time)" in text
    assert "the 3 groups left would take about 9 more minutes" in text
