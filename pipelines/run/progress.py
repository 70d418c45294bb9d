"""Progress bars for long work (rich), silenced by `--quiet`. The core never prints; it takes an
optional `progress(done, total, **metrics)` callback and the pipelines pass one of these.

When stderr is not a terminal (nohup, a batch job, `2> log`) a bar would show only once it ends,
so the progress is written as plain lines instead: one every 30 s or every tenth of the work,
whichever comes first, with done/total and the time left.
"""

from __future__ import annotations

import sys
import time
from contextlib import contextmanager
from typing import Callable, Iterator

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

ProgressCallback = Callable[..., None]

console = Console(stderr=True)
LOG_EVERY_SECONDS = 30.0
LOG_PARTS = 10  # a line each time another tenth of the work is done


class ProgressLog:
    """`update(done, total=None, **metrics)` that writes a line when `LOG_EVERY_SECONDS` have passed
    since the last one or `done` has crossed the next tenth of `total`, and when the work ends
    (`finish`; not when it fails)."""

    def __init__(self, description: str, total: int, clock: Callable[[], float] = time.monotonic) -> None:
        self.description, self.total, self.clock = description, total, clock
        self.started = self.last_line = clock()
        self.next_part = 1
        self.done = 0
        self.written = 0  # `done` at the last line

    def __call__(self, done: int, total: int | None = None, **metrics: float) -> None:
        self.done, self.total = done, total if total is not None else self.total
        now = self.clock()
        part = done * LOG_PARTS // self.total if self.total > 0 else 0
        finished = done >= self.total and done != self.written
        if now - self.last_line >= LOG_EVERY_SECONDS or part >= self.next_part or finished:
            self.next_part = max(self.next_part, part + 1)
            self.write(now, metrics)

    def finish(self) -> None:
        """The last line, unless the last update wrote it."""
        if self.done != self.written:
            self.write(self.clock(), {})

    def write(self, now: float, metrics: dict[str, float]) -> None:
        elapsed = now - self.started
        line = f"{self.description}: {self.done}/{self.total}"
        if self.total > 0:
            line += f" ({100 * self.done / self.total:.0f}%)"
        line += f", {_duration(elapsed)} elapsed"
        if 0 < self.done < self.total:
            line += f", about {_duration(elapsed / self.done * (self.total - self.done))} left"
        print(f"{line}  {_metrics_text(metrics)}".rstrip(), file=sys.stderr, flush=True)
        self.last_line, self.written = now, self.done


def _duration(seconds: float) -> str:
    minutes, seconds = divmod(round(seconds), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}:{minutes:02d}:{seconds:02d}" if hours else f"{minutes}:{seconds:02d}"


def _metrics_text(metrics: dict[str, float]) -> str:
    return "  ".join(
        f"{name} {value:.4g}" if isinstance(value, float) else f"{name} {value}"
        for name, value in metrics.items()
    )


@contextmanager
def progress_bar(description: str, total: int, quiet: bool = False) -> Iterator[ProgressCallback]:
    """Yield `update(done, total=None, **metrics)`; metrics are shown after the bar."""
    if quiet:
        yield lambda done, total=None, **metrics: None
        return
    if not console.is_terminal:
        log = ProgressLog(description, total)
        yield log
        log.finish()
        return
    columns = (
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[metrics]}"),
    )
    with Progress(*columns, console=console, transient=False) as bar:
        task = bar.add_task(description, total=total, metrics="")

        def update(done: int, total: int | None = None, **metrics: float) -> None:
            bar.update(
                task,
                completed=done,
                total=total if total is not None else bar.tasks[0].total,
                metrics=_metrics_text(metrics),
            )

        yield update
