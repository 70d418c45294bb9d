"""FQE of a policy's form, fitted once per run and cached: the model terms of DM, DR and WDR.

Q-hat of a (policy, form) is a property of the policy, the form and the data, not of the report:
each fit's terms on the test split (Q-hat of the logged action and V-hat, per row) are kept in
`DIR/eval/.cache/fqe-<slot>-<key>.npz` (pipelines/run/run_cache.py), fit 0 on the whole training split
and fits 1..R on resamples of its stays (`sepsis_rl.evaluation.off_policy.fqe_model_terms`). The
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
from typing import Any

import numpy as np
import torch

from pipelines.run.artifacts import RunFolder, file_sha256
from pipelines.run.behaviour_cache import RunPhysician
from pipelines.run.progress import progress_bar
from pipelines.run.run_cache import cache_key, cached_arrays
from sepsis_rl.data.views import LoggedSteps
from sepsis_rl.evaluation.config import FQEConfig
from sepsis_rl.evaluation.estimators import GAMMA
from sepsis_rl.evaluation.forms import PolicyForm
from sepsis_rl.evaluation.off_policy import ModelTerms, fqe_model_terms
from sepsis_rl.policy.base import Policy

CACHE_FORMAT = 1  # bump when what the cache holds changes meaning


def folder_identity(folder: Path) -> dict[str, str]:
    """What a saved policy's fits depend on: the hashes of its files (not where the folder lies)."""
    paths = [folder / name for name in ("config.json", "weights.pt")]
    return {path.name: file_sha256(path) if path.is_file() else "absent" for path in paths}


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
    planned_fits: int | None = None  # the fits asked of this object in all: progress says "FQE fit k of N"
    fits_asked: int = field(default=0, init=False)

    def model_terms(
        self, label: str, identity: dict[str, str], policy: Policy, form: PolicyForm, fits: range
    ) -> list[ModelTerms]:
        """The terms of each fit in `fits` (0: all training stays; r >= 1: refit r) of `policy` in
        `form`; `label` names the policy in the cache's file names and the progress bar."""
        probabilities: dict[str, np.ndarray] = {}  # pi_e of each split, computed once and only on a miss

        def pi_e(split: str, steps: LoggedSteps) -> np.ndarray:
            if split not in probabilities:
                behaviour = self.physician.probabilities(split, steps) if form.needs_behaviour else None
                probabilities[split] = form.probabilities(policy, steps.states, behaviour)
            return probabilities[split]

        settings = self._settings(identity, form)
        found = []
        for fit in fits:
            self.fits_asked += 1  # a cached fit counts too: k says how far through the N the work is
            counted = f"FQE fit {self.fits_asked} of {self.planned_fits}:" if self.planned_fits else "FQE"

            def compute(fit: int = fit, counted: str = counted) -> dict[str, np.ndarray]:
                title = f"{counted} {label} ({form.describe()}, " + (
                    "all train)" if fit == 0 else f"refit {fit})"
                )
                with progress_bar(title, total=self.config.n_iterations, quiet=self.quiet) as progress:
                    terms = fqe_model_terms(
                        self.train,
                        self.test,
                        pi_e("train", self.train),
                        pi_e("test", self.test),
                        self.config,
                        self.seed,
                        self.device,
                        fit,
                        progress,
                    )
                return {"q_hat": terms.q_hat, "v_hat": terms.v_hat}

            slot = "fqe-" + _digest({"policy": label, "form": form.describe(), "fit": fit})
            key = cache_key(
                [f"format {CACHE_FORMAT}", json.dumps({**settings, "fit": fit}, sort_keys=True)], []
            )
            arrays = cached_arrays(self.run, slot, key, compute)
            found.append(ModelTerms(arrays["q_hat"], arrays["v_hat"]))
        return found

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
