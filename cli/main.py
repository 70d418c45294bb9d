"""`sepsis-rl`: the command-line entry point. Each command lives in its own module of `cli/`."""

from __future__ import annotations

import typer

from cli import (
    cohort,
    demo,
    evaluate,
    experiment,
    export,
    fit_reward,
    maze,
    preprocess,
    recommend,
    relabel,
    simulate,
    status,
    study,
    train_policy,
)

app = typer.Typer(
    name="sepsis-rl",
    help="Offline clinical RL with trajectory-preference credit assignment (sepsis, PointMaze).",
    rich_markup_mode="rich",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)

app.command("preprocess")(preprocess.preprocess)
app.command("fit-reward")(fit_reward.fit_reward)
app.command("relabel")(relabel.relabel)
app.command("train-policy")(train_policy.train_policy)
app.command("evaluate")(evaluate.evaluate)
app.command("maze")(maze.maze)
app.command("demo")(demo.demo)
app.command("cohort")(cohort.cohort)
app.command("simulate")(simulate.simulate)
app.command("recommend")(recommend.recommend)
app.add_typer(experiment.app, name="experiment")
app.add_typer(study.app, name="study")
app.command("export")(export.export)
app.command("status")(status.status)

if __name__ == "__main__":
    app()
