"""`sepsis-rl experiment FILE.toml` (the grid) and `sepsis-rl experiment report SOURCE` (reports/paper/).

A typer group whose default command is `run`: `experiment FILE.toml` is `experiment run FILE.toml`.
"""

from pathlib import Path
from typing import Annotated, Optional

import typer
from typer.core import TyperGroup

from cli.common import FLAG_METAVAR, QuietOption, echo_summary, guarded
from cli.options import config_option
from pipelines.stages.presets import PRESETS, PresetConfig
from pipelines.studies.executors import ExecutionConfig, make_executor
from sepsis_rl.config import build_config
from sepsis_rl.errors import UserInputError

PAPER_REPORTS = Path("reports/paper")  # the default --out of `experiment report`


class _RunByDefault(TyperGroup):
    """`experiment FILE ...` runs the grid; `experiment report SOURCE` (and `experiment run FILE`) as named."""

    def parse_args(self, ctx, args):
        if args and args[0] not in self.commands and not args[0].startswith("-"):
            args = ["run", *args]
        return super().parse_args(ctx, args)


app = typer.Typer(
    cls=_RunByDefault,
    no_args_is_help=True,
    add_completion=False,  # the root command has none either
    help="The paper's experiments as one resumable grid (local process pool or Ray), and their report.",
)


@app.command("run")
@guarded
def run(
    grid: Annotated[
        Path, typer.Argument(help="The grid's TOML file (pipelines/configs/paper.toml, paper_small.toml).")
    ],
    run_dir: Annotated[
        Optional[Path], typer.Option("--run", help="Run folder of the grid; default runs/<FILE's stem>.")
    ] = None,
    executor: config_option(ExecutionConfig, "executor") = None,
    address: config_option(ExecutionConfig, "address") = None,
    workers: config_option(ExecutionConfig, "workers") = None,
    retries: config_option(ExecutionConfig, "retries") = None,
    threads: config_option(ExecutionConfig, "threads") = None,
    preset: config_option(PresetConfig, "preset") = None,
    only: Annotated[
        Optional[str],
        typer.Option(
            "--only", help="Only the cells whose id matches one of these comma-separated globs, e.g. '*-s0'."
        ),
    ] = None,
    dry_run: Annotated[
        bool,
        typer.Option(
            "--dry-run",
            help="List the groups of seeds and which seeds are already done.",
            metavar=FLAG_METAVAR,
        ),
    ] = False,
    quiet: QuietOption = False,
) -> None:
    """Run every cell of the grid not finished yet (train-policy + evaluate per group of seeds, after
    the shared preprocess and one reward fit per setting), then write DIR/experiment/results.parquet."""
    from pipelines.run.artifacts import RunFolder
    from pipelines.studies.experiment import ExperimentConfig, run_experiment

    if preset is not None and preset not in PRESETS:  # else the file would be blamed for the flag's value
        raise UserInputError(f"--preset: must be one of {', '.join(PRESETS)}, got {preset!r}")
    config = build_config(ExperimentConfig, grid, preset=preset)
    execution = build_config(
        ExecutionConfig,
        executor=executor,
        address=address,
        workers=workers,
        retries=retries,
        threads=threads,
    )
    pool = make_executor(execution, config.cpus_per_cell, config.gpus_per_cell)
    folder = RunFolder(run_dir if run_dir is not None else Path("runs") / grid.stem)
    if dry_run:
        echo_summary(run_experiment(config, folder, pool, only=only, dry_run=True))
        return
    with folder.lock():  # one driver per grid; its workers write the cells' own files
        echo_summary(run_experiment(config, folder, pool, only=only, quiet=quiet))


@app.command("report")
@guarded
def report(
    source: Annotated[
        list[Path],
        typer.Argument(
            help="The grid's run folder, or a folder of its results (e.g. reports/paper/data), or its "
            "results.parquet; several: runs of the grid under different presets (--preset), reported side by side, "
            "and the results reported before (e.g. reports/paper/data) beside a later sitting's runs; a cell in "
            "several is the last one's."
        ),
    ],
    out: Annotated[
        Path, typer.Option("--out", help="Folder of the report, its figures and data/ (the results it read).")
    ] = PAPER_REPORTS,
) -> None:
    """Write the paper's Figure 3, Tables 1, 6, 7 and Figures 4, 6, 7 from a grid's results, beside the
    paper's numbers; the results are copied to OUT/data/, from which the report rebuilds."""
    from pipelines.studies.paper_report import write_paper_report

    echo_summary(write_paper_report(source if len(source) > 1 else source[0], out))
