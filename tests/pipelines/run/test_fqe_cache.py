"""The FQE fits of one evaluate are counted across its policies and refits: "FQE fit k of N"."""

from contextlib import contextmanager

import numpy as np

from pipelines.run import fqe_cache
from pipelines.run.artifacts import RunFolder
from pipelines.run.fqe_cache import RunFQE
from sepsis_rl.evaluation.config import FQEConfig


class GreedyForm:
    needs_behaviour = False

    def describe(self):
        return "greedy"

    def probabilities(self, policy, states, behaviour):
        return np.ones((len(states), 1))


class Steps:
    states = np.zeros((3, 2))


def test_progress_titles_count_every_fit_of_every_policy(tmp_path, monkeypatch):
    titles = []

    @contextmanager
    def recording_bar(description, total, quiet=False):
        titles.append(description)
        yield lambda done, total=None, **metrics: None

    def fitted(train, test, pi_e_train, pi_e_test, config, seed, device, fit, progress):
        return fqe_cache.ModelTerms(np.full(3, float(fit)), np.zeros(3))

    monkeypatch.setattr(fqe_cache, "progress_bar", recording_bar)
    monkeypatch.setattr(fqe_cache, "fqe_model_terms", fitted)

    def evaluate():
        fqe = RunFQE(
            RunFolder(tmp_path),
            Steps(),
            Steps(),
            "reward_terminal",
            None,
            FQEConfig(),
            0,
            "cpu",
            planned_fits=6,
        )
        return [
            fqe.model_terms(name, {"weights.pt": name}, None, GreedyForm(), range(3)) for name in ("a", "b")
        ]

    first = evaluate()
    assert titles == [
        "FQE fit 1 of 6: a (greedy, all train)",
        "FQE fit 2 of 6: a (greedy, refit 1)",
        "FQE fit 3 of 6: a (greedy, refit 2)",
        "FQE fit 4 of 6: b (greedy, all train)",
        "FQE fit 5 of 6: b (greedy, refit 1)",
        "FQE fit 6 of 6: b (greedy, refit 2)",
    ]
    titles.clear()
    assert [terms.q_hat[0] for terms in evaluate()[1]] == [terms.q_hat[0] for terms in first[1]] == [0, 1, 2]
    assert titles == []  # every fit came from the cache
