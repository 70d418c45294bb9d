"""The data a trained model learnt from, and the check that it is this run's.

A run's data is known by the fingerprint of its fitted transform (`CohortTransform.fingerprint`:
the normalisation, the action bins and the state columns). train-policy writes the record of the
table it trained on (that fingerprint and the run folder the table belongs to) into each policy's
config.json, fit-reward into its model's config.json; evaluate, recommend, simulate and relabel
refuse a model whose record is not this run's data, since its states and dose bins would mean
something else here: a model from another run, one trained before the data was preprocessed
again, or one trained with `--data` from another run's table.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from pipelines.run.artifacts import RunFolder
from sepsis_rl.errors import UserInputError
from sepsis_rl.features.transform import CohortTransform
from sepsis_rl.policy.storage import read_trained_on

SHOWN_DIGITS = 12  # of a fingerprint in a message: enough to tell two apart


def data_record(run: RunFolder) -> dict[str, str] | None:
    """The record of this run's data (fingerprint and run folder); None for a run without
    DIR/data/transform.json, whose tables were made by hand."""
    if not run.transform.is_file():
        return None
    try:
        payload = json.loads(run.transform.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise UserInputError(f"{run.transform}: not valid JSON ({error})") from None
    return {
        "data_fingerprint": CohortTransform.from_dict(payload).fingerprint,
        "run": os.path.abspath(run.root),
    }


def run_of_table(table: Path) -> RunFolder | None:
    """The run whose preprocess made `table` (DIR/data/<split>.parquet, or its relabelled copy);
    None for a table outside a run folder."""
    folder = Path(os.path.abspath(table)).parent
    for root in (folder.parent, folder.parent.parent):
        run = RunFolder(root)
        if folder in (run.data, run.relabelled) and run.transform.is_file():
            return run
    return None


def same_data(first: dict[str, str] | None, second: dict[str, str] | None) -> bool:
    """Whether two records are of the same data (a copied run's too); two absent records count as
    the same: tables made by hand, with no transform to tell them apart."""
    return (first or {}).get("data_fingerprint") == (second or {}).get("data_fingerprint")


def require_trained_on(what: str, trained_on: dict[str, str] | None, run: RunFolder, retrain: str) -> None:
    """A one-line error unless `what` (e.g. `--policy DIR/policies/x`) learnt from this run's data.
    `retrain` is the command that makes it again on this data. A record-less model (saved before
    models recorded their data) is refused too: nothing shows it matches, and a mismatch gives
    wrong doses without any other sign."""
    here = data_record(run)
    if same_data(trained_on, here):
        return
    if trained_on is None:
        raise UserInputError(
            f"{what}: records no fingerprint of the data it learnt from (saved before models "
            f"recorded it), so it may not match the data of run {run.root}; {retrain}"
        )
    theirs = f"data {trained_on['data_fingerprint'][:SHOWN_DIGITS]}"
    ours = f"data {here['data_fingerprint'][:SHOWN_DIGITS]}" if here else f"no {run.transform.name}"
    if here is not None and trained_on["run"] == here["run"]:
        raise UserInputError(
            f"{what}: learnt from the data of run {run.root} before it was preprocessed again "
            f"({theirs} then, {ours} now); {retrain}"
        )
    origin = RunFolder(Path(trained_on["run"]))
    holds_it = origin.transform.is_file() and same_data(data_record(origin), trained_on)
    raise UserInputError(
        f"{what}: learnt from the data of run {origin.root} ({theirs}), not from that of run "
        f"{run.root} ({ours}); {f'use --run {origin.root}, or ' if holds_it else ''}{retrain}"
    )


def require_policy_of_run(folder: Path, run: RunFolder) -> None:
    """`require_trained_on` for the policy in `folder` (read after `load_policy` accepted it)."""
    require_trained_on(
        f"--policy {folder}",
        read_trained_on(folder),
        run,
        f"retrain it with `sepsis-rl train-policy --run {run.root}`",
    )
