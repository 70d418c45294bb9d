"""The online experiments' runs (`maze`, `minigrid`): one job per method and seed, through the
experiment executors' process pool, each finished job saved at once so that an interrupted command
resumes without redoing it.

A job's result lands in `<method folder>/seeds/s<seed>.json` (its curve, speed and the key of the
settings that made it) and its network's weights beside the method's other files; a later command
with the same settings reuses it (pipelines/studies/resumable.py), with other settings reruns it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import pandas as pd

from pipelines.run.artifacts import write_json
from pipelines.run.progress import progress_bar
from pipelines.studies.executors import LocalExecutor
from pipelines.studies.resumable import settings_key, stored_if_current
from sepsis_rl.errors import UserInputError
from sepsis_rl.runtime import save_tensors

Job = tuple[dict, str, int]  # (the online settings as JSON, method, seed)


def online_job(
    run_online: Callable[..., Any],
    config_class: type,
    network: str,
    job: Job,
    progress: Callable[..., None] | None = None,
) -> dict[str, Any]:
    """One method and seed, a job of the executor (bind the first three with functools.partial):
    the loop's curve and speed, and the weights of its agent's `network` (on the CPU)."""
    settings, method, seed = job
    result = run_online(config_class(**settings), method, seed, progress)
    weights = getattr(result.agent, network).state_dict()
    return {
        "curve": result.curve,
        "steps_per_second": result.steps_per_second,
        "wall_seconds": result.wall_seconds,
        "weights": {name: tensor.cpu() for name, tensor in weights.items()},
    }


def seed_result_path(method_folder: Path, seed: int) -> Path:
    return method_folder / "seeds" / f"s{seed}.json"


def run_online_jobs(
    run_job: Callable[..., dict[str, Any]],
    settings: dict,
    methods: list[str],
    seeds: list[int],
    method_folder: Callable[[str], Path],
    weights_name: str,
    workers: int,
    label: str,
    total_steps: int,
    quiet: bool = False,
) -> dict[tuple[str, int], dict[str, Any]]:
    """Every (method, seed): `run_job((settings, method, seed), progress)` -> {"curve",
    "steps_per_second", "wall_seconds", "weights"}, or the stored result where one is current.
    Returns {(method, seed): {"curve", "steps_per_second", "wall_seconds"}}; the weights are at
    `<method folder>/<weights_name>-s<seed>.pt`."""
    results: dict[tuple[str, int], dict[str, Any]] = {}
    pending: list[Job] = []
    for method in methods:
        for seed in seeds:
            stored = stored_if_current(
                seed_result_path(method_folder(method), seed), job_key(settings, method, seed)
            )
            weights = method_folder(method) / f"{weights_name}-s{seed}.pt"
            if stored is not None and weights.is_file():
                results[method, seed] = {**stored, "curve": pd.DataFrame(stored["curve"])}
            else:
                pending.append((settings, method, seed))

    def keep(job: Job, result: dict[str, Any]) -> None:
        _, method, seed = job
        folder = method_folder(method)
        save_tensors(result["weights"], folder / f"{weights_name}-s{seed}.pt")
        kept = {
            "curve": result["curve"],
            "steps_per_second": result["steps_per_second"],
            "wall_seconds": result["wall_seconds"],
        }
        write_json(
            seed_result_path(folder, seed),
            {
                "key": job_key(settings, method, seed),
                **kept,
                "curve": result["curve"].to_dict(orient="records"),
            },
        )
        results[method, seed] = kept

    if workers == 1 or len(pending) <= 1:
        for job in pending:
            with progress_bar(f"{label} {job[1]} seed {job[2]}", total=total_steps, quiet=quiet) as progress:
                keep(job, run_job(job, progress))
    else:
        with progress_bar(f"{label} {len(pending)} runs", total=len(pending), quiet=quiet) as progress:
            for done, (job, outcome) in enumerate(LocalExecutor(workers).map(run_job, pending), start=1):
                if outcome.error is not None:
                    raise UserInputError(f"{label} {job[1]} seed {job[2]}: {outcome.error}")
                keep(job, outcome.value)
                progress(done, len(pending))
    return results


def job_key(settings: dict, method: str, seed: int) -> str:
    return settings_key({"settings": settings, "method": method, "seed": seed})
