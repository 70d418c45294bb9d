"""Progress bars for long work (rich), silenced by `--quiet`. The core never prints; it takes an
optional `progress(done, total, **metrics)` callback and the pipelines pass one of these."""

from __future__ import annotations

from contextlib import contextmanager
from typing import Callable, Iterator

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

ProgressCallback = Callable[..., None]

console = Console(stderr=True)


@contextmanager
def progress_bar(description: str, total: int, quiet: bool = False) -> Iterator[ProgressCallback]:
    """Yield `update(done, total=None, **metrics)`; metrics are shown after the bar."""
    if quiet:
        yield lambda done, total=None, **metrics: None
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
            text = "  ".join(
                f"{name} {value:.4g}" if isinstance(value, float) else f"{name} {value}"
                for name, value in metrics.items()
            )
            bar.update(
                task, completed=done, total=total if total is not None else bar.tasks[0].total, metrics=text
            )

        yield update
