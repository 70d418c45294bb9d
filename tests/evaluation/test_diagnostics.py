import numpy as np
import pytest

from sepsis_rl.evaluation.diagnostics import diagnose


class FixedQ:
    """A policy whose Q-values are given; greedy = argmax."""

    n_actions = 3

    def __init__(self, q: np.ndarray | None, greedy: np.ndarray | None = None) -> None:
        self.q, self.greedy = q, greedy

    def q_values(self, states):
        return self.q

    def greedy_action(self, states):
        return self.greedy if self.greedy is not None else np.argmax(self.q, axis=1)


def test_diagnostics_by_hand():
    states = np.zeros((4, 1), np.float32)
    q = np.array([[5.0, 0.0, 0.0], [0.0, 4.0, 0.0], [0.0, 0.0, 3.0], [2.0, 0.0, 0.0]])  # greedy 0, 1, 2, 0
    logged = np.array([0, 0, 2, 1])
    behaviour = np.array([[0.5, 0.5, 0.0], [0.995, 0.005, 0.0], [0.2, 0.2, 0.6], [0.9, 0.1, 0.0]])
    returns = np.array([1.0, 2.0, 3.0, 6.0])
    result = diagnose(FixedQ(q), states, logged, returns, behaviour)
    assert result.unsupported_share == 0.25  # state 1: pi_b(1) = 0.005 < 0.01
    assert result.physician_probability == pytest.approx((0.5 + 0.005 + 0.6 + 0.9) / 4)
    assert result.mean_greedy_q == pytest.approx((5 + 4 + 3 + 2) / 4)
    assert result.mean_logged_q == pytest.approx((5 + 0 + 3 + 0) / 4)
    assert result.mean_return == 3.0 and result.overestimation == pytest.approx(3.5 - 3.0)
    # histograms: greedy (2/4, 1/4, 1/4), logged (2/4, 1/4, 1/4): the same, TV 0; two of four agree
    assert result.action_tv == 0.0 and result.agreement == 0.5


def test_a_policy_without_q_gets_no_q_diagnostics():
    behaviour = np.full((2, 3), 1 / 3)
    result = diagnose(
        FixedQ(None, greedy=np.array([2, 2])), np.zeros((2, 1)), np.array([0, 1]), np.zeros(2), behaviour
    )
    assert result.mean_greedy_q is None and result.overestimation is None
    assert result.action_tv == 1.0 and result.agreement == 0.0


def test_rows_must_agree():
    with pytest.raises(ValueError, match="same rows"):
        diagnose(
            FixedQ(np.zeros((2, 3))), np.zeros((2, 1)), np.array([0]), np.zeros(2), np.full((2, 3), 1 / 3)
        )
