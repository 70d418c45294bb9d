"""Kill tests: SIGKILL each long stage (a real `sepsis-rl` process) at a random moment. No partial
artifact is ever visible, the manifest stays valid JSON, and the rerun (`--resume` where the stage
has it) ends with the same files, byte for byte, as an uninterrupted run."""

from __future__ import annotations

import json
import random
import shutil
import time
from pathlib import Path

import pytest

from tests.hardening.harness import (
    kill_after,
    leftover_temporaries,
    run_files,
    sepsis_rl,
    start_sepsis_rl,
    unreadable_artifacts,
)

# tiny settings: a few patients, a few steps, checkpoints often (one TOML file per stage)
TINY_CONFIG = {
    "fit-reward": "[fit_reward]\nsteps = 300\neval_every = 50\nembed_dim = 16\nfeedforward_dim = 32\nn_layers = 1\n",
    "train-policy": "[train_policy.algo_config]\ncheckpoint_every = 100\nhidden = 32\n",
    "evaluate": "[evaluate]\nbootstrap = 50\nfqe_refits = 0\nground_truth_patients = 100\n"
    "[evaluate.fqe]\nn_iterations = 6\nsteps_per_iteration = 20\nbatch_size = 128\n",
}
STAGES = {  # stage -> (its arguments, the rerun's extra arguments, the stages it needs first)
    "preprocess": (["--patients", "60"], [], []),
    "fit-reward": ([], ["--resume"], ["preprocess"]),
    "relabel": ([], [], ["preprocess", "fit-reward"]),
    "train-policy": (
        ["--algo", "d3qn", "--reward", "preference", "--steps", "400", "--seeds", "0,1"],
        ["--resume"],
        ["preprocess", "fit-reward", "relabel"],
    ),
    "evaluate": (
        ["--policy", "d3qn-preference-*", "--name", "tiny", "--ground-truth"],
        [],
        ["preprocess", "fit-reward", "relabel", "train-policy"],
    ),
    "maze": (["--method", "preference", "--maze", "umaze", "--steps", "1500", "--eval-every", "500"], [], []),
}


def stage_command(stage: str, run: Path, configs: Path, extra: list[str] = ()) -> list[str]:
    config = configs / f"{stage}.toml"
    settings = ["--config", str(config)] if config.is_file() else []
    return [stage, *STAGES[stage][0], *extra, "--run", str(run), *settings, "--quiet"]


def run_stage(stage: str, run: Path, config: Path, extra: list[str] = ()) -> float:
    started = time.monotonic()
    done = sepsis_rl(*stage_command(stage, run, config, extra))
    assert done.returncode == 0, done.stderr
    return time.monotonic() - started


def kill_and_rerun(stage: str, base: Path, config: Path, rng: random.Random) -> dict:
    """The stage uninterrupted in one copy of `base`, killed at a random moment and rerun in
    another; what a kill left and whether the rerun's files equal the uninterrupted run's."""
    whole, killed = base.parent / f"{stage}-whole", base.parent / f"{stage}-killed"
    for copy in (whole, killed):
        shutil.rmtree(copy, ignore_errors=True)
        if base.exists():
            shutil.copytree(base, copy)
    seconds = run_stage(stage, whole, config)
    delay = rng.uniform(0.3, 1.0) * seconds
    was_killed = kill_after(start_sepsis_rl(*stage_command(stage, killed, config)), delay)
    partial = unreadable_artifacts(killed) if killed.exists() else []
    manifest_ok = not (killed / "manifest.json").exists() or bool(
        json.loads((killed / "manifest.json").read_text())["stages"]
    )
    run_stage(stage, killed, config, STAGES[stage][1])
    return {
        "stage": stage,
        "killed": was_killed,
        "after_s": round(delay, 1),
        "partial": partial,
        "manifest_ok": manifest_ok,
        "same": run_files(whole) == run_files(killed),
        "leftovers": leftover_temporaries(killed),
        "last_stage": json.loads((killed / "manifest.json").read_text())["stages"][-1]["stage"],
    }


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    """The tiny configs' folder and one run folder per stage holding what that stage needs."""
    root = tmp_path_factory.mktemp("kill")
    config = root / "configs"
    config.mkdir()
    for stage, text in TINY_CONFIG.items():
        (config / f"{stage}.toml").write_text(text)
    done, bases = root / "pipeline", {}
    for stage in ["preprocess", "fit-reward", "relabel", "train-policy", "evaluate"]:
        bases[stage] = root / f"base-{stage}"
        if done.exists():
            shutil.copytree(done, bases[stage])
        run_stage(stage, done, config)
    bases["maze"] = root / "base-maze"
    return config, bases


@pytest.mark.slow
@pytest.mark.parametrize("stage", list(STAGES))
def test_a_killed_stage_leaves_no_partial_artifact_and_reruns_to_the_same_files(stage, prepared):
    config, bases = prepared
    outcome = kill_and_rerun(stage, bases[stage], config, random.Random(stage))
    assert outcome["partial"] == [] and outcome["manifest_ok"], outcome
    assert outcome["same"] and outcome["leftovers"] == [], outcome
    assert outcome["last_stage"] == stage
