"""The online experiments' jobs: each (method, seed) kept as it finishes, reused while its settings
are unchanged, rerun when they change."""

import pandas as pd
import pytest
import torch

from pipelines.run.online_runs import run_online_jobs

CALLS = []


def fake_run(job, progress=None):
    settings, method, seed = job
    CALLS.append((method, seed))
    if settings.get("fail_on") == [method, seed]:
        raise RuntimeError("killed")
    curve = pd.DataFrame(
        {"step": [0, 10], "success_rate": [0.0, seed / 10], "train_success_rate": [None, 0.5]}
    )
    return {
        "curve": curve,
        "steps_per_second": 100.0 + seed,
        "wall_seconds": 1.0,
        "weights": {"w": torch.ones(2)},
    }


def run(tmp_path, settings, run_job=fake_run):
    CALLS.clear()
    return run_online_jobs(
        run_job,
        settings,
        ["a", "b"],
        [0, 1],
        lambda method: tmp_path / method,
        "policy",
        1,
        "test",
        10,
        quiet=True,
    )


def test_finished_seeds_are_reused_and_changed_settings_rerun(tmp_path):
    first = run(tmp_path, {"steps": 10})
    assert sorted(CALLS) == [("a", 0), ("a", 1), ("b", 0), ("b", 1)]
    assert (tmp_path / "b" / "policy-s1.pt").is_file()
    again = run(tmp_path, {"steps": 10})
    assert CALLS == []  # nothing rerun
    pd.testing.assert_frame_equal(again["b", 1]["curve"], first["b", 1]["curve"])
    assert again["a", 1]["steps_per_second"] == 101.0
    run(tmp_path, {"steps": 20})
    assert len(CALLS) == 4  # other settings: every seed again


def test_an_interrupted_command_resumes_after_its_last_finished_seed(tmp_path):
    with pytest.raises(RuntimeError):
        run(tmp_path, {"steps": 10, "fail_on": ["b", 0]})
    assert CALLS == [("a", 0), ("a", 1), ("b", 0)]
    kept = run(  # the same settings, the job no longer failing: only the unfinished seeds run
        tmp_path,
        {"steps": 10, "fail_on": ["b", 0]},
        lambda job, progress=None: fake_run(({"steps": 10}, *job[1:]), progress),
    )
    assert CALLS == [("b", 0), ("b", 1)] and set(kept) == {("a", 0), ("a", 1), ("b", 0), ("b", 1)}
