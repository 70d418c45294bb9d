"""Where an experiment's jobs run: `local` (a process pool on this machine) or `ray` (Ray core tasks,
on a local Ray instance or an existing cluster).

Both take a module-level function and a list of jobs and yield `(job, outcome)` as each job ends,
in the order they end. A job that raises is an `Outcome` with `error` set (the others go on); a
worker process that dies (killed, out of memory) has its job run again, up to `retries` times,
before it too is reported as failed. The function writes its results itself (into the run folder,
on storage every worker shares); what it returns is the small summary the driver shows.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Iterator, Literal, TypeVar

import pydantic

from sepsis_rl.config import StrictConfig
from sepsis_rl.errors import ParameterError, UserInputError

Job = TypeVar("Job")


@dataclass
class Outcome:
    """What one job gave: its return value, or the one-line error it failed with."""

    value: Any = None
    error: str | None = None


def attempt(function: Callable[[Any], Any], job: Any) -> Outcome:
    """Run one job in the worker; an exception becomes the job's error line, not the worker's death."""
    try:
        return Outcome(value=function(job))
    except Exception as error:  # noqa: BLE001 - a failed cell is reported, the rest continue
        # where in this project it failed: the deepest frame outside the installed libraries
        frames = [
            frame
            for frame in traceback.extract_tb(error.__traceback__)
            if "site-packages" not in frame.filename
        ]
        where = f" ({os.path.basename(frames[-1].filename)}:{frames[-1].lineno})" if frames else ""
        return Outcome(error=f"{type(error).__name__}: {error}{where}")


def _pool_worker_start() -> None:
    """One torch thread each, so N workers use N cores and do not contend; and a worker whose
    driver is gone (killed) exits rather than run the cells still queued to it."""
    import torch

    torch.set_num_threads(1)
    driver = os.getppid()

    def exit_with_the_driver() -> None:
        while os.getppid() == driver:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=exit_with_the_driver, daemon=True).start()


class LocalExecutor:
    """A pool of `workers` processes (spawned) on this machine; a job may use `threads_per_job`
    torch threads: `threads`, or by default the cores shared among the workers (fewer workers than
    cores: several each). Set `threads` where other work shares the machine: threads beyond the
    free cores wait on each other and run slower than one."""

    name = "local"

    def __init__(self, workers: int = 1, retries: int = 2, threads: int | None = None) -> None:
        if threads is not None and threads < 1:
            raise ParameterError("threads", f"must be at least 1, got {threads}")
        self.workers, self.retries, self.threads = workers, retries, threads

    @property
    def threads_per_job(self) -> int:
        if self.threads is not None:
            return self.threads
        return max(1, (os.cpu_count() or 1) // self.workers)

    def map(self, function: Callable[[Job], Any], jobs: Iterable[Job]) -> Iterator[tuple[Job, Outcome]]:
        pending, tries = list(jobs), 0
        context = multiprocessing.get_context("spawn")  # fork would copy the parent's torch threads
        while pending:
            retry = []
            with ProcessPoolExecutor(
                self.workers, mp_context=context, initializer=_pool_worker_start
            ) as pool:
                futures = {pool.submit(attempt, function, job): job for job in pending}
                while futures:
                    finished, _ = wait(futures, return_when=FIRST_COMPLETED)
                    for future in finished:
                        job = futures.pop(future)
                        try:
                            yield job, future.result()
                        except BrokenProcessPool:  # a worker died: every job in flight is lost with it
                            if tries < self.retries:
                                retry.append(job)
                            else:
                                yield job, Outcome(error=f"worker process died ({tries + 1} tries)")
            pending, tries = retry, tries + 1


class RayExecutor:
    """One Ray task per job, with the CPUs and GPUs asked for; Ray reruns a task whose worker dies.

    `address` None starts a local Ray instance with `workers` CPUs (or joins the one this process
    already started); `auto` or `HOST:PORT` joins a running cluster (`ray start --head`)."""

    name = "ray"

    def __init__(
        self,
        address: str | None = None,
        workers: int = 1,
        cpus: float = 1.0,
        gpus: float = 0.0,
        retries: int = 2,
    ) -> None:
        try:
            import ray
        except ModuleNotFoundError:
            raise UserInputError(
                '--executor ray: Ray is not installed; install it with `pip install -e ".[ray]"`'
            ) from None
        self.ray, self.address, self.workers = ray, address, workers
        self.cpus, self.gpus, self.retries = cpus, gpus, retries

    def map(self, function: Callable[[Job], Any], jobs: Iterable[Job]) -> Iterator[tuple[Job, Outcome]]:
        ray = self.ray
        started_here = not ray.is_initialized()
        if started_here:
            local = {"num_cpus": self.workers} if self.address is None else {}
            ray.init(address=self.address, include_dashboard=False, log_to_driver=False, **local)
        try:
            task = ray.remote(attempt).options(
                num_cpus=self.cpus, num_gpus=self.gpus, max_retries=self.retries, name=function.__name__
            )
            running = {task.remote(function, job): job for job in jobs}
            while running:
                finished, _ = ray.wait(list(running), num_returns=1)
                job = running.pop(finished[0])
                try:
                    yield job, ray.get(finished[0])
                except ray.exceptions.RayError as error:  # the worker died more often than `retries`
                    yield job, Outcome(error=f"{type(error).__name__}: {str(error).splitlines()[0]}")
        finally:
            if started_here:
                ray.shutdown()


EXECUTORS = {executor.name: executor for executor in (LocalExecutor, RayExecutor)}


class ExecutionConfig(StrictConfig):
    """Where and how wide a grid runs (the `experiment` command's options)."""

    executor: Literal[tuple(EXECUTORS)] = pydantic.Field(
        "local", description="local: a process pool on this machine; ray: one Ray task per cell"
    )
    workers: int = pydantic.Field(
        1,
        ge=1,
        description="local: worker processes (the cores shared among them as torch threads); ray without --address: CPUs of the Ray instance started",
    )
    address: str | None = pydantic.Field(
        None, description="ray: the running cluster to join (auto, or HOST:PORT of `ray start --head`)"
    )
    retries: int = pydantic.Field(2, ge=0, description="times a cell whose worker process died is run again")
    threads: int | None = pydantic.Field(
        None,
        ge=1,
        description="local: torch threads of each job (default: the cores over the workers; 1 where other work shares the machine)",
    )


def make_executor(
    config: ExecutionConfig, cpus: float = 1.0, gpus: float = 0.0
) -> LocalExecutor | RayExecutor:
    """The executor the config names; `cpus` and `gpus` are what each Ray task asks for."""
    if config.executor == "local":
        if config.address is not None:
            raise UserInputError("--address: only with --executor ray")
        return LocalExecutor(config.workers, config.retries, config.threads)
    if config.threads is not None:
        raise UserInputError("--threads: only with --executor local (a Ray task's threads are its CPUs)")
    return RayExecutor(config.address, config.workers, cpus, gpus, config.retries)
