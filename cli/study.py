"""`sepsis-rl study ...`: the studies behind reports/, one command each. Every report starts with
the command that regenerates it.

- `study simulator`: the synthetic cohort's calibration (reports/simulator.md),
- `study policy-quality`: every learner and reward in truth, on the simulator (reports/policy_quality.md),
- `study ope`: which off-policy estimator and form track the truth (reports/ope.md).
- `study paper-preset`: the paper preset's learner settings in truth (reports/paper_preset.md).
- `study minigrid`, `study maze`: Table 8 and Figure 2 against the paper (reports/minigrid/table8.md,
  reports/maze/figure2.md).

A study's code is imported when it runs, so `sepsis-rl study --help` stays light.
"""

from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from cli.common import QuietOption, echo_summary, guarded
from cli.options import config_option
from pipelines.studies.config import SimulatorReportConfig
from sepsis_rl.config import build_config

REPORTS = Path("reports")
STUDY_RUN = Path("runs/policy-quality")  # the OPE study's zoo is the policy-quality run's policies
CONFIGS = Path("pipelines/configs")

OutOption = Annotated[
    Path, typer.Option("--out", help="Folder of the report; its figures go to OUT/figures/.")
]
StudyConfigOption = Annotated[Path, typer.Option("--config", help="The study's TOML file.")]
StudyRunOption = Annotated[
    Path, typer.Option("--run", help="Run folder of the study: its data, policies and cached results.")
]

FromTableOption = Annotated[
    bool,
    typer.Option(
        "--from-table", help="Render the report from OUT's data/ alone (its committed results tables)."
    ),
]


def _only_option(what: str) -> Any:
    return Annotated[
        Optional[str],
        typer.Option(
            "--only",
            help=f"Only the {what} whose name matches this glob, and no report: processes with "
            "disjoint globs share the work, then a run without --only writes the report.",
        ),
    ]


app = typer.Typer(
    no_args_is_help=True,
    add_completion=False,  # the root command has none either
    help="The studies that regenerate reports/: one command per report.",
)


@app.command("simulator")
@guarded
def simulator(
    patients: config_option(SimulatorReportConfig, "patients") = None,
    rollout_patients: config_option(SimulatorReportConfig, "rollout_patients") = None,
    seed: config_option(SimulatorReportConfig, "seed") = None,
    out: OutOption = REPORTS,
) -> None:
    """The simulator's calibration: OUT/simulator.md.

    The cohort against the paper's Table 3, the reference policies' true mortality, the physician's
    action mix, the hand reward against the outcome and how early hypotension shows in later labs.
    """
    from pipelines.studies.simulator_report import write_report

    config = build_config(
        SimulatorReportConfig, patients=patients, rollout_patients=rollout_patients, seed=seed
    )
    echo_summary({"written": str(write_report(config, out))})


@app.command("policy-quality")
@guarded
def policy_quality(
    config: StudyConfigOption = CONFIGS / "policy_quality.toml",
    run: StudyRunOption = STUDY_RUN,
    out: OutOption = REPORTS,
    only: _only_option("variants") = None,
    from_table: FromTableOption = False,
    quiet: QuietOption = False,
) -> None:
    """Every learner and reward in truth, on the simulator (or ICU-Sepsis): OUT/policy_quality.md.

    Makes the run in --run when it is missing (simulated, or logged on ICU-Sepsis's MDP where the
    config's source says), trains every variant of the config (the algo x reward grid and its
    ablations) and scores each seed's greedy policy in truth (rolled out on the same new patients;
    on ICU-Sepsis exact, by dynamic programming), with the diagnostics that explain the ranking. Resumable: a variant whose settings are unchanged is
    not trained again. Its results tables go to OUT/data/, from which --from-table rebuilds the report
    in seconds.
    """
    from pipelines.run.artifacts import RunFolder
    from pipelines.studies.policy_quality import PolicyQualityConfig, build_report, render_from_data

    rebuild = f"sepsis-rl study policy-quality --from-table --out {out}"
    if from_table:
        echo_summary({"written": str(render_from_data(out, rebuild))})
        return
    settings = build_config(PolicyQualityConfig, config)
    command = f"sepsis-rl study policy-quality --config {config} --run {run} --out {out}"
    written = build_report(settings, RunFolder(run), out, rebuild, quiet, only, data_command=command)
    echo_summary(
        {"written": str(written)} if written is not None else {"computed": f"the variants matching {only}"}
    )


@app.command("ope")
@guarded
def ope(
    config: StudyConfigOption = CONFIGS / "ope_study.toml",
    run: StudyRunOption = STUDY_RUN,
    out: OutOption = REPORTS,
    only: _only_option("zoo members") = None,
    from_table: FromTableOption = False,
    quiet: QuietOption = False,
) -> None:
    """Which off-policy estimator and policy form track the truth: OUT/ope.md.

    The zoo is the policies of a `study policy-quality` run; per estimator and form: Spearman's
    rank correlation with the true value, the regret of deploying the top-estimated policy and the
    intervals' coverage. Resumable like policy-quality. Before parallel runs with --only, run once
    with `--only none`, so that one process searches and caches the KNN counts. Its estimates go to
    OUT/data/, from which --from-table rebuilds the report in seconds.
    """
    from pipelines.run.artifacts import RunFolder
    from pipelines.studies.ope_study import OPEStudyConfig, render_from_data, run_study

    rebuild = f"sepsis-rl study ope --from-table --out {out}"
    if from_table:
        echo_summary({"written": str(render_from_data(out, rebuild))})
        return
    settings = build_config(OPEStudyConfig, config)
    command = f"sepsis-rl study ope --config {config} --run {run} --out {out}"
    written = run_study(settings, RunFolder(run), out, rebuild, quiet, only, data_command=command)
    echo_summary(
        {"written": str(written)} if written is not None else {"computed": f"the members matching {only}"}
    )


@app.command("paper-preset")
@guarded
def paper_preset(
    config: StudyConfigOption = CONFIGS / "paper_preset.toml",
    run: StudyRunOption = Path("runs/paper-preset"),
    out: OutOption = REPORTS,
    from_table: FromTableOption = False,
    quiet: QuietOption = False,
) -> None:
    """The paper preset's learner settings in truth, each against the product defaults: OUT/paper_preset.md.

    d3qn-ec under the product defaults, under each setting of the paper preset alone and under all
    of them, on the same seeds, data and new patients; each difference with its 95% interval over
    the seeds. Resumable like policy-quality.
    """
    from pipelines.run.artifacts import RunFolder
    from pipelines.studies.paper_preset import PaperPresetStudyConfig, build, render_from_data

    rebuild = f"sepsis-rl study paper-preset --from-table --out {out}"
    if from_table:
        echo_summary({"written": str(render_from_data(out, rebuild))})
        return
    settings = build_config(PaperPresetStudyConfig, config)
    command = f"sepsis-rl study paper-preset --config {config} --run {run} --out {out}"
    echo_summary({"written": str(build(settings, RunFolder(run), out, rebuild, quiet, data_command=command))})


def _online_command(name: str, make_target: str, default_run: str, doc: str) -> None:
    """`study NAME`: one of the online experiments' reports (pipelines/studies/online_report.py)."""

    def command(
        run: Annotated[
            Path,
            typer.Option(
                "--run", help=f"Run folder of the `sepsis-rl {name}` commands (`make {make_target}`)."
            ),
        ] = Path(default_run),
        out: OutOption = REPORTS,
        from_table: FromTableOption = False,
    ) -> None:
        from pipelines.studies.online_report import EXPERIMENTS, write_report

        rebuild = f"sepsis-rl study {name} --from-table --out {out}"
        written = write_report(EXPERIMENTS[name], None if from_table else run, out, rebuild)
        echo_summary({"written": str(written)})

    command.__doc__ = doc
    app.command(name)(guarded(command))


_online_command(
    "minigrid",
    "table8",
    "runs/table8",
    """Table 8 against the paper, paired over seeds: OUT/minigrid/table8.md.

    Gathers every task's curves of --run into OUT/minigrid/data/ (a row per task, method, seed and
    evaluation), then renders the report from those tables; --from-table renders them alone.
    """,
)
_online_command(
    "maze",
    "figure2",
    "runs/figure2",
    """Figure 2 against the paper's claims, paired over seeds: OUT/maze/figure2.md.

    Gathers the medium maze's curves of --run into OUT/maze/data/, then renders the report from
    those tables; --from-table renders them alone.
    """,
)
