"""FQE of a policy's form, fitted once per run and cached: the model terms of DM, DR and WDR.

Q-hat of a (policy, form) is a property of the policy, the form and the data, not of the report:
each fit's terms on the test split (Q-hat of the logged action and V-hat, per row) are kept in
`DIR/eval/.cache/fqe-<slot>-<key>.npz` (pipelines/run/run_cache.py), fit 0 on the whole training split
and fits 1..R on resamples of its stays (`sepsis_rl.evaluation.off_policy.fqe_model_terms`). The
fits one call asks for that the cache lacks, of every policy asked, are fitted together as the
members of one stacked network; a cached fit is read, never refitted. The
key hashes the policy's files (or a reference policy's name), the form, the train and test tables,
the transform, the reward column, the physician model where the form reads it (the mixture), the
FQE settings, the seed, the device kind and torch's thread count (a fit's sums depend on both);
any change is a new fit. Another `evaluate` of the same policy and form (another report,
bootstrap, ground truth, more refits) and the OPE study read the fits instead of repeating them.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from pipelines.run.artifacts import RunFolder, file_sha256
from pipelines.run.behaviour_cache import RunPhysician
from pipelines.run.progress import progress_bar
from pipelines.run.run_cache import cache_key, read_cached, write_cached
from sepsis_rl.data.views import LoggedSteps
from sepsis_rl.evaluation.config import FQEConfig
from sepsis_rl.evaluation.estimators import GAMMA
from sepsis_rl.evaluation.forms import PolicyForm
from sepsis_rl.evaluation.off_policy import FQEFit, ModelTerms, fqe_model_terms
from sepsis_rl.policy.base import Policy, logged_inputs

CACHE_FORMAT = 2  # bump when what the cache holds changes meaning (2: the stacked network's initialisation)


def folder_identity(folder: Path) -> dict[str, str]:
    """What a saved policy's fits depend on: the hashes of its files (not where the folder lies)."""
    paths = [folder / name for name in ("config.json", "weights.pt")]
    return {path.name: file_sha256(path) if path.is_file() else "absent" for path in paths}


@dataclass(frozen=True)
class FQERequest:
    """The fits asked of one policy in one form: `fits` 0 (all training stays) and r >= 1 (refit r);
    `label` names the policy in the cache's file names, `identity` is what its fits depend on."""

    label: str
    identity: dict[str, str]
    policy: Policy
    form: PolicyForm
    fits: range


@dataclass
class RunFQE:
    """The FQE fits of a run's policies on the outcome reward `reward` (the column `train.rewards` holds)."""

    run: RunFolder
    train: LoggedSteps
    test: LoggedSteps
    reward: str
    physician: RunPhysician
    config: FQEConfig
    seed: int
    device: str
    quiet: bool = True
    # over this object's calls: fits made and fits read from the cache (a report's time holds only the first)
    fitted: int = field(default=0, init=False)
    cached: int = field(default=0, init=False)

    def model_terms(self, requests: Sequence[FQERequest]) -> list[list[ModelTerms]]:
        """The terms of every fit of every request, in the requests' order: read from the cache, and
        those it lacks fitted in one stacked network (one progress bar, its title saying how many
        members are fitted and how many came from the cache)."""
        found: list[list[ModelTerms | None]] = [[None] * len(request.fits) for request in requests]
        missing: list[tuple[int, int, str, str]] = []  # (request, position in its fits, slot, key)
        for index, request in enumerate(requests):
            settings = self._settings(request.identity, request.form)
            for position, fit in enumerate(request.fits):
                slot = "fqe-" + _digest(
                    {"policy": request.label, "form": request.form.describe(), "fit": fit}
                )
                key = cache_key(
                    [f"format {CACHE_FORMAT}", json.dumps({**settings, "fit": fit}, sort_keys=True)], []
                )
                arrays = read_cached(self.run, slot, key)
                if arrays is None:
                    missing.append((index, position, slot, key))
                else:
                    found[index][position] = ModelTerms(arrays["q_hat"], arrays["v_hat"])
        if missing:
            stacked = sorted({index for index, *_ in missing})  # the requests with a fit to make
            fits = [
                FQEFit(stacked.index(index), requests[index].fits[position])
                for index, position, *_ in missing
            ]
            fitted = self._fit([requests[index] for index in stacked], fits, sum(map(len, found)))
            for (index, position, slot, key), terms in zip(missing, fitted):
                write_cached(self.run, slot, key, {"q_hat": terms.q_hat, "v_hat": terms.v_hat})
                found[index][position] = terms
        self.fitted += len(missing)
        self.cached += sum(map(len, found)) - len(missing)
        return found

    def _fit(self, policies: list[FQERequest], fits: list[FQEFit], total: int) -> list[ModelTerms]:
        """`fits` (of `policies`, by index) as the members of one stacked network, out of `total`
        fits asked."""
        pi_e: dict[str, list[np.ndarray]] = {"train": [], "test": []}
        for request in policies:
            for split, steps in (("train", self.train), ("test", self.test)):
                behaviour = (
                    self.physician.probabilities(split, steps) if request.form.needs_behaviour else None
                )
                inputs = logged_inputs(request.policy, steps)
                pi_e[split].append(request.form.probabilities(request.policy, inputs, behaviour))
        title = f"FQE: {len(fits)} of {total} fits in one stacked network ({total - len(fits)} cached)"
        with progress_bar(title, total=self.config.n_iterations, quiet=self.quiet) as progress:
            return fqe_model_terms(
                self.train,
                self.test,
                pi_e["train"],
                pi_e["test"],
                fits,
                self.config,
                self.seed,
                self.device,
                progress,
            )

    def _settings(self, identity: dict[str, str], form: PolicyForm) -> dict[str, Any]:
        """What every fit of `identity` in `form` depends on, besides the fit's index."""
        physician = (
            {
                "n_neighbors": self.physician.n_neighbors,
                "probability_floor": self.physician.policy.config.probability_floor,
            }
            if form.needs_behaviour
            else None
        )
        return {
            "policy": identity,
            "form": form.describe(),
            "data": self._data,
            "reward": self.reward,
            "physician": physician,
            "fqe": self.config.model_dump(),
            "gamma": GAMMA,
            "seed": self.seed,
            # a fit's floating-point sums depend on the device kind and the thread count
            "device": self.device.split(":")[0],
            "threads": torch.get_num_threads(),
        }

    @cached_property
    def _data(self) -> dict[str, str]:
        """The hashes of the files the fits read: the train and test tables and the transform."""
        paths = [self.run.transform, self.run.split("train"), self.run.split("test")]
        return {path.name: file_sha256(path) if path.is_file() else "absent" for path in paths}


def _digest(value: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(value, sort_keys=True).encode()).hexdigest()[:16]
