"""Each long study's committed report is what its committed results tables rebuild: the command at
its top (`--from-table`), run on a copy of its data/, writes the same markdown."""

import shutil
from pathlib import Path

import pytest

from pipelines.studies import ope_study, paper_preset, policy_quality
from pipelines.studies.online_report import FIGURE2, TABLE8, write_report

REPO = Path(__file__).resolve().parents[3]
REBUILDS = {  # report -> its folder's renderer from data/
    "reports/icu_sepsis/policy_quality.md": policy_quality.render_from_data,
    "reports/baselines/policy_quality.md": policy_quality.render_from_data,
    "reports/icu_sepsis/ope.md": ope_study.render_from_data,
    "reports/ope.md": ope_study.render_from_data,
    "reports/paper_preset.md": paper_preset.render_from_data,
    "reports/minigrid/table8.md": lambda out, command: write_report(TABLE8, None, out.parent, command),
    "reports/maze/figure2.md": lambda out, command: write_report(FIGURE2, None, out.parent, command),
}


@pytest.mark.parametrize("report", sorted(REBUILDS))
def test_the_committed_report_is_what_its_committed_tables_rebuild(report, tmp_path, monkeypatch):
    committed = REPO / report
    command = committed.read_text().splitlines()[2].split("`")[1]
    assert "--from-table" in command  # the report is headed by the command that rebuilds it
    out = tmp_path / committed.parent.name
    shutil.copytree(committed.parent / "data", out / "data")
    # the OPE reports read each other's metric tables (ope_accuracy.MEASURED): from the repository
    monkeypatch.chdir(REPO)
    written = REBUILDS[report](out, command)
    assert written.read_text() == committed.read_text()
