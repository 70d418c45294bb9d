"""The paper report on a hand-made results table: its numbers are the table's, a claim agrees or
contradicts only where its paired interval excludes zero, ties are named, one seed gives no verdict;
and reports/paper/README.md (Table 5's scale) and reports/paper_small/README.md are what their
committed results tables rebuild."""

import json
import tomllib
from pathlib import Path

import pandas as pd
import pytest

from pipelines.studies.experiment import ExperimentConfig
from pipelines.studies.paper_report import write_paper_report
from sepsis_rl.errors import UserInputError

REPO = Path(__file__).resolve().parents[3]
PATIENTS = 500  # paper_small.toml's ground_truth_patients, the grid.json of these tests


def cells(
    algo: str,
    reward: str,
    seeds: list[tuple[int, float, float]],
    blocks: str = "",
    labels_changed: int = 0,
    reward_val_log_loss: float = 0.39,
    **setting,
) -> list[dict]:
    """One results row per (seed, wdr, true mortality); a learned reward's rows get `setting`."""
    logged = reward in ("hand", "terminal")
    described = {"episodic": None, "noise": None, "eta1": None, "eta2": None} if logged else {
        "episodic": "terminal", "noise": 0.0, "eta1": 0.3, "eta2": 0.7, **setting
    }  # fmt: skip
    setting_id = "logged" if logged else "{episodic}-n{noise:g}-eta{eta1:g}-{eta2:g}".format(**described)
    stem = f"{algo}-{reward}"
    return [
        {
            "cell": f"{stem}-s{seed}" if logged else f"{setting_id}/{stem}-s{seed}",
            "blocks": blocks or ("figure3" if logged else "figure3,table1,table7"),
            "setting": setting_id,
            **described,
            "algo": algo,
            "reward": reward,
            "seed": seed,
            "status": "ok",
            "error": None,
            "policy_form": "greedy",
            "wdr": wdr,
            "ess": 40.0,
            "paper_wdr": wdr + 1,
            "estimated_mortality": 0.1,
            "true_mortality": mortality,
            "physician_wdr": 9.5,
            "physician_estimated_mortality": 0.14,
            "physician_true_mortality": 0.13,
            "physician_model_true_mortality": 0.16,
            "wall_seconds": 10.0,
            "labels_changed": None if logged else labels_changed,
            "label_stays": None if logged else 420,
            "reward_val_log_loss": None if logged else reward_val_log_loss,
            "reward_majority_log_loss": None if logged else 0.40,
            "setting_wall_seconds": None if logged else 30.0,
            "greedy_action_counts": list(range(25)),
        }
        for seed, wdr, mortality in seeds
    ]


def report(tmp_path: Path, rows: list[dict], grid_file: str = "paper_small.toml") -> str:
    folder = tmp_path / "results"
    folder.mkdir()
    pd.DataFrame(rows).to_parquet(folder / "results.parquet")
    grid = tomllib.loads((REPO / "pipelines/configs" / grid_file).read_text())
    (folder / "grid.json").write_text(
        json.dumps(ExperimentConfig.model_validate(grid).model_dump(mode="json"))
    )
    write_paper_report(folder, tmp_path / "out")
    return (tmp_path / "out" / "README.md").read_text()


def line(text: str, start: str) -> str:
    (found,) = [row for row in text.splitlines() if row.startswith(start)]
    return found


@pytest.fixture(scope="module")
def figure3(tmp_path_factory) -> str:
    ours = [(0, 10.0, 0.10), (1, 10.4, 0.11), (2, 10.2, 0.12)]
    rows = [
        *cells("d3qn-ec", "preference", ours),
        *cells("d3qn-ec", "hand", [(0, 9.0, 0.12), (1, 9.2, 0.10), (2, 9.1, 0.13)]),
        *cells("cql", "hand", ours),  # the same numbers on every seed
        *cells("tabular-q", "hand", [(0, 8.0, 0.30)]),  # one seed
    ]
    return report(tmp_path_factory.mktemp("figure3"), rows)


def test_the_table_shows_the_results_numbers_under_the_paper_s_names(figure3):
    assert line(figure3, "| Ours |") == (
        "| Ours | d3qn-ec / preference / product | 3 | 10.20 +- 0.20 | 11.20 +- 0.20 | 40 | 10.0% | 11.0% "
        "| WDR 13.15 +- 0.68, est. mortality 6.53% |"
    )
    assert line(figure3, "| Physician |").startswith(
        "| Physician | the simulated physicians (logged actions) / product | - | 9.50 (observed) | - | - | 14.0% | 13.0% |"
    )
    assert line(figure3, "| (our physician model) |").startswith(
        "| (our physician model) | the KNN physician model in closed loop / product | - | - | - | - | - | 16.0% |"
    )
    # the rows no grid ran stay
    assert line(figure3, "| MoE |").startswith("| MoE | moe / hand / product | not run |")
    assert line(figure3, "| FQIRF |").startswith("| FQIRF | fqi-rf / hand / product | not run |")


def test_a_claim_agrees_only_where_its_interval_excludes_zero(figure3):
    # WDR: ours - D3QN-EC = 1.0, 1.2, 1.1: mean 1.1 +- t(2) 4.303 * 0.1 / sqrt(3) = 0.25
    # true mortality: -0.02, +0.01, -0.01, with the patients' variance
    # (0.11 * 0.89 + 0.1167 * 0.8833) / 500 beside the seeds' 0.0153^2 / 3: holds zero
    assert line(figure3, "| D3QN-EC | +") == (
        "| D3QN-EC | +1.10, 95% interval [+0.85, +1.35] (3 paired seeds) | agrees "
        "| -0.7 points, 95% interval [-10.1, +8.8] (3 paired seeds) | inconclusive |"
    )
    assert line(figure3, "- Ours above the physicians on WDR").endswith(
        ": +0.70, 95% interval [+0.20, +1.20] (3 paired seeds): **agrees**."
    )


def test_ties_are_named_and_one_seed_gives_no_verdict(figure3):
    assert line(figure3, "| CQL | +") == (
        "| CQL | +0.00, 95% interval [+0.00, +0.00] (3 paired seeds) | tie "
        "| +0.0 points, 95% interval [-8.5, +8.5] (3 paired seeds) | tie |"
    )
    assert line(figure3, "| TQL | +") == (
        "| TQL | +2.00 (1 seed) | inconclusive: 1 seed | -20.0 points (1 seed) | inconclusive: 1 seed |"
    )
    # no best among rows that tie or are not apart
    assert "Ours has the lowest true mortality of the methods run: **inconclusive**" in figure3


def test_a_setting_that_changes_no_label_is_the_default_not_ranked(tmp_path):
    default = [(0, 10.0, 0.10), (1, 10.4, 0.11), (2, 10.2, 0.12)]
    rows = [
        *cells("d3qn-ec", "preference", default),
        *cells("d3qn-ec", "preference", default, eta1=0.4, eta2=0.6, labels_changed=0, blocks="table7"),
        *cells(
            "d3qn-ec",
            "preference",
            [(0, 8.0, 0.10), (1, 8.2, 0.11), (2, 8.1, 0.12)],
            eta1=0.1,
            eta2=0.9,
            labels_changed=9,
            blocks="table7",
        ),
    ]
    text = report(tmp_path, rows)
    assert line(text, "| product | terminal | (0.4, 0.6) |") == (
        "| product | terminal | (0.4, 0.6) | 0 of 420 | identical to (0.3, 0.7) |  |  |  |  |  |  | 12.72 +- 0.41 |"
    )
    assert line(text, "- terminal: (0.4, 0.6) change no stay's label").startswith(
        "- terminal: (0.4, 0.6) change no stay's label: the same reward model and policy as (0.3, 0.7), so not ranked."
    )
    # (0.3, 0.7) - (0.1, 0.9) = 2.0, 2.2, 2.1 on WDR
    assert line(text, "- terminal: (0.3, 0.7) against (0.1, 0.9), WDR higher").endswith(
        ": +2.10, 95% interval [+1.85, +2.35] (3 paired seeds): **agrees**."
    )
    assert "(0.3, 0.7) against (0.4, 0.6)" not in text
    assert "\nPreset product:\n\n- terminal: (0.3, 0.7) against (0.1, 0.9)" in text  # claims by preset


def test_a_partial_run_of_paper_toml_lists_each_group_still_to_run_with_its_missing_seeds(tmp_path):
    ours = [(0, 10.0, 0.10), (1, 10.4, 0.11)]  # 2 of paper.toml's 10 seeds, product preset only
    text = report(tmp_path, cells("d3qn-ec", "preference", ours), grid_file="paper.toml")
    product_figure3 = line(text, "- product, figure3: ")
    assert product_figure3.startswith(
        "- product, figure3: `terminal-n0-eta0.3-0.7/d3qn-ec-preference` (seeds 2-9), "
    )
    assert "`d3qn-ec-hand` (seeds 0-9)" in product_figure3 and "`mb-ppo-hand` (seeds 0-9)" in product_figure3
    assert "`terminal-n0-eta0.3-0.7/d3qn-ec-preference` (seeds 0-9)" in line(text, "- paper, figure3: ")
    assert "`hand-sum-n0-eta0.3-0.7/d3qn-ec-rrd-biased` (seeds 0-9)" in line(text, "- product, table6: ")
    # the commands name exactly the missing cells: a group's seeds left, or all of it by its glob
    product = line(
        text, "- product: `sepsis-rl experiment pipelines/configs/paper.toml --run runs/paper --only '"
    )
    only = product.split("--only '")[1].split("'")[0].split(",")
    assert only[:9] == [f"terminal-n0-eta0.3-0.7/d3qn-ec-preference-s{seed}" for seed in range(2, 10)] + [
        "d3qn-ec-hand-s*"
    ]
    paper = line(
        text,
        "- paper: `sepsis-rl experiment pipelines/configs/paper.toml --preset paper --run runs/paper-paper",
    )
    assert "'terminal-n0-eta0.3-0.7/d3qn-ec-preference-s*," in paper
    assert "Figure 3's rows not run here: product D3QN-EC, D3QN-H," in text
    # Table 6 has no cell: a sentence, not an empty table
    table6 = text.split("## Table 6")[1].split("## Table 7")[0]
    assert "None of this table's cells has run yet" in table6 and "| reward |" not in table6


def test_the_cost_counts_each_cell_at_its_algorithm_s_time_and_names_the_untimed_algorithms(tmp_path):
    rows = cells("d3qn", "hand", [(0, 9.0, 0.12), (1, 9.2, 0.12)])  # product preset, 2 of 10 seeds
    for row in rows:
        row["wall_seconds"] = 360.0
    cost = line(report(tmp_path, rows, grid_file="paper.toml"), "**Cost.** ")
    assert cost.startswith(
        "**Cost.** 2 cells of the product preset took 0.20 worker-hours (per cell: d3qn 360 s)"
    )
    assert "no reward setting timed" in cost
    # paper.toml has 10 d3qn-hand cells per preset: 1.0 h; left: 8 product + 10 paper at 360 s = 1.8 h
    assert "about 1.0 worker-hours per preset" in cost and "about 1.8 worker-hours in all" in cost
    assert "fqi-rf's 10 cells per preset" in cost and "d3qn-ec's" in cost and "d3qn's" not in cost


def test_a_grid_of_its_own_lists_nothing_still_to_run(figure3):
    assert "**Still to run**" not in figure3  # paper_small.toml's run is not paper.toml's


@pytest.mark.parametrize("name", ["paper", "paper_small"])
def test_the_committed_report_is_what_its_committed_results_rebuild(name, tmp_path, monkeypatch):
    committed = REPO / "reports" / name
    monkeypatch.chdir(REPO)
    out = tmp_path / name
    write_paper_report(Path(f"reports/{name}/data"), out)
    rebuilt = (out / "README.md").read_text().replace(str(out), f"reports/{name}")
    assert rebuilt == (committed / "README.md").read_text()


def test_two_presets_runs_are_reported_side_by_side_in_figure3_and_the_tables(tmp_path):
    """Two grids' results (product, paper) merge into one data/ table, each row tagged by its run's
    preset; Figure 3 and Tables 1, 7 show a row per preset and judge each preset on its own pairs."""
    grid = ExperimentConfig.model_validate(
        tomllib.loads((REPO / "pipelines/configs/paper_small.toml").read_text())
    )
    runs = {}
    # the reward model's val log-loss per (preset, R_ep): the paper's lower on terminal, equal on hand-sum
    log_loss = {("product", "terminal"): 0.39, ("paper", "terminal"): 0.30, ("product", "hand-sum"): 0.35}
    log_loss["paper", "hand-sum"] = 0.35
    for preset, shift in (("product", 0.0), ("paper", 0.05)):
        folder = tmp_path / preset
        folder.mkdir()
        rows = [
            *cells(
                "d3qn-ec",
                "preference",
                [(0, 10.0, 0.10 + shift), (1, 10.4, 0.11 + shift), (2, 10.2, 0.12 + shift)],
                reward_val_log_loss=log_loss[preset, "terminal"],
            ),
            *cells(
                "d3qn-ec",
                "preference",
                [(0, 10.0, 0.10), (1, 10.4, 0.11)],
                blocks="table1",
                episodic="hand-sum",
                reward_val_log_loss=log_loss[preset, "hand-sum"],
            ),
            *cells("d3qn-ec", "hand", [(0, 9.0, 0.12), (1, 9.2, 0.10), (2, 9.1, 0.13)]),
        ]
        pd.DataFrame(rows).to_parquet(folder / "results.parquet")
        config = grid.model_copy(update={"preset": preset}).model_dump(mode="json")
        (folder / "grid.json").write_text(json.dumps(config))
        runs[preset] = folder
    write_paper_report([runs["product"], runs["paper"]], tmp_path / "out")
    merged = pd.read_parquet(tmp_path / "out" / "data" / "results.parquet")
    assert merged.groupby("preset").size().to_dict() == {"paper": 8, "product": 8}
    text = (tmp_path / "out" / "README.md").read_text()
    assert "Presets run: paper, product." in text
    assert "The `paper` rows take every stage's values from the paper preset instead" in text
    assert "WDR of the **softmax** form (eq. 14), the `bins` map, the KNN physician at k = 300" in text
    assert "### The paper's claims, checked (preset product)" in text
    assert "### The paper's claims, checked (preset paper)" in text
    product_row = line(text, "| Ours | d3qn-ec / preference / product |")
    paper_row = line(text, "| Ours | d3qn-ec / preference / paper |")
    assert "11.0%" in product_row and "16.0%" in paper_row
    # Table 1 (noise 0 of the preference cells): a row per preset, each of its own seeds, side by side
    table1 = text.split("## Table 1")[1].split("## Table 6")[0].splitlines()
    rows = [row for row in table1 if row.startswith(("| paper | terminal | 0 ", "| product | terminal | 0 "))]
    assert len(rows) == 2 and rows[0].startswith("| paper |")
    assert "16.0%" in rows[0] and "11.0%" in rows[1]
    assert (
        "the paper preset's val log-loss is the lower in 1 of the 2 settings both ran, the higher in 0, equal in 1. "
        "One fit per setting, so no interval" in text
    )
    table7 = text.split("## Table 7")[1].split("## Figure 4")[0]
    assert "| paper | terminal | (0.3, 0.7) |" in table7 and "| product | terminal | (0.3, 0.7) |" in table7
    # the rebuild from data/ gives the same report
    write_paper_report(tmp_path / "out" / "data", tmp_path / "again")
    assert (tmp_path / "again" / "README.md").read_text().replace(
        str(tmp_path / "again"), str(tmp_path / "out")
    ) == text


def results_source(
    folder: Path, rows: list[dict], preset: str = "product", curves: list[dict] = (), **cohort
) -> Path:
    """A folder of results as a run writes them: results.parquet, curves.parquet, grid.json (paper_small.toml
    under `preset`) and, with `cohort`, cohort.json."""
    folder.mkdir()
    pd.DataFrame(rows).to_parquet(folder / "results.parquet")
    columns = ["cell", "algo", "reward", "seed", "preset", "step", "paper_wdr", "true_mortality"]
    pd.DataFrame(list(curves), columns=columns).to_parquet(folder / "curves.parquet")
    grid = ExperimentConfig.model_validate(
        tomllib.loads((REPO / "pipelines/configs/paper_small.toml").read_text())
    )
    (folder / "grid.json").write_text(
        json.dumps(grid.model_copy(update={"preset": preset}).model_dump(mode="json"))
    )
    if cohort:
        (folder / "cohort.json").write_text(json.dumps(cohort))
    return folder


def test_a_later_sitting_s_runs_add_to_the_committed_results_and_replace_only_their_own_cells(tmp_path):
    """The committed table (both presets) and a new sitting's run folder, which holds only its own
    cells: the merge keeps every committed row, adds the new ones, takes a cell held by both from the
    later source (its curve too), and a failed row of the later source does not undo a finished one."""
    cohort = json.loads((REPO / "reports/paper/data/cohort.json").read_text())
    committed_rows = [
        *cells("d3qn-ec", "hand", [(0, 9.0, 0.12), (1, 9.2, 0.10)]),
        *[{**row, "preset": "paper"} for row in cells("d3qn-ec", "hand", [(0, 8.0, 0.2)])],
    ]
    committed_rows = [{"preset": "product", **row} for row in committed_rows]
    curve = {
        "algo": "d3qn-ec",
        "reward": "hand",
        "seed": 1,
        "preset": "product",
        "step": 100,
        "true_mortality": 0.2,
    }
    committed = results_source(
        tmp_path / "committed",
        committed_rows,
        curves=[{**curve, "cell": "d3qn-ec-hand-s1", "paper_wdr": 1.0}],
        **cohort,
    )
    later_rows = [
        *cells("d3qn-ec", "hand", [(1, 9.9, 0.11)]),  # seed 1 again: the later run's row wins
        *cells("d3qn-ec", "preference", [(0, 10.0, 0.10), (1, 10.4, 0.11)]),
        {
            **cells("d3qn-ec", "hand", [(0, float("nan"), float("nan"))])[0],
            "status": "failed",
            "error": "killed",
        },
    ]
    later = results_source(
        tmp_path / "later",
        later_rows,
        curves=[{**curve, "cell": "d3qn-ec-hand-s1", "paper_wdr": 2.0}],
        **cohort,
    )
    write_paper_report([committed, later], tmp_path / "out")
    merged = pd.read_parquet(tmp_path / "out" / "data" / "results.parquet").set_index(["preset", "cell"])
    assert sorted(merged.index) == sorted(
        [("product", "d3qn-ec-hand-s0"), ("product", "d3qn-ec-hand-s1"), ("paper", "d3qn-ec-hand-s0")]
        + [("product", f"terminal-n0-eta0.3-0.7/d3qn-ec-preference-s{seed}") for seed in (0, 1)]
    )
    assert merged.loc[("product", "d3qn-ec-hand-s1"), "wdr"] == 9.9
    assert merged.loc[("product", "d3qn-ec-hand-s0"), ["status", "wdr"]].tolist() == ["ok", 9.0]
    assert merged.loc[("paper", "d3qn-ec-hand-s0"), "wdr"] == 8.0
    curves = pd.read_parquet(tmp_path / "out" / "data" / "curves.parquet")
    assert curves["paper_wdr"].tolist() == [2.0]
    # the merged data/ is a source of its own: the report rebuilds from it alone
    write_paper_report(tmp_path / "out" / "data", tmp_path / "again")
    assert len(pd.read_parquet(tmp_path / "again" / "data" / "results.parquet")) == 5


def test_results_of_other_data_are_refused(tmp_path):
    rows, cohort = (
        cells("d3qn-ec", "hand", [(0, 9.0, 0.12)]),
        {"test_stays": 3, "physician_action_counts": [1, 2]},
    )
    first = results_source(tmp_path / "a", rows, **cohort)
    other_split = results_source(
        tmp_path / "b", rows, "paper", **{**cohort, "physician_action_counts": [2, 1]}
    )
    with pytest.raises(UserInputError, match="logged actions differ"):
        write_paper_report([first, other_split], tmp_path / "out")
    grid = json.loads((other_split / "grid.json").read_text())
    grid["preprocess"]["patients"] = 700
    (other_split / "grid.json").write_text(json.dumps(grid))
    with pytest.raises(UserInputError, match="preprocess differs"):
        write_paper_report([first, other_split], tmp_path / "out")
