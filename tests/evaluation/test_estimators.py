"""WIS, per-horizon WIS, WDR (eq. 14), DR and DM on hand-computed cases, and their properties."""

import numpy as np
import pytest

from sepsis_rl.data.views import StepLayout
from sepsis_rl.evaluation.estimators import (
    REWARD_BOUND,
    OffPolicyTerms,
    direct_method,
    dr,
    effective_sample_size,
    estimator_weights,
    observed_value,
    per_horizon_wis,
    trajectory_weights,
    wdr,
    wis,
)

GAMMA = 0.5  # a round discount keeps the hand computation short (see conftest.two_trajectories)


def test_finished_trajectory_keeps_its_last_ratio(two_trajectories):
    terms = two_trajectories
    assert terms.ratios.tolist() == [[2.0, 1.0], [0.5, 1.0]]  # B's padded step has ratio 1
    assert terms.rewards[1, 1] == terms.q_logged[1, 1] == terms.v[1, 1] == 0.0


def test_wis_by_hand(two_trajectories):
    # rho_A = 2, rho_B = 0.5; G_A = 0.5 * 15 = 7.5, G_B = -15: (2 * 7.5 - 0.5 * 15) / 2.5 = 3
    assert wis(two_trajectories, gamma=GAMMA) == pytest.approx([3.0])


def test_per_horizon_wis_by_hand(two_trajectories):
    # one stay per horizon: WIS_2 = 7.5, WIS_1 = -15, each with share 1/2
    assert per_horizon_wis(two_trajectories, gamma=GAMMA) == pytest.approx([-3.75])


def test_wdr_by_hand(two_trajectories):
    # w_0 = w_1 = (0.8, 0.2) (B keeps its weight after it ends), w_-1 = (0.5, 0.5)
    # t=0: 0.8 * (0 - 1) + 0.2 * (-15 - 5) + 0.5 * 3 + 0.5 * 6 = -0.3
    # t=1: 0.8 * (15 - 2) + 0.8 * 4 = 13.6, discounted 6.8
    assert wdr(two_trajectories, gamma=GAMMA) == pytest.approx([6.5])


def test_wdr_without_model_is_per_decision_wis(two_trajectories):
    terms = two_trajectories
    no_model = OffPolicyTerms(
        terms.rewards, terms.ratios, np.zeros_like(terms.v), np.zeros_like(terms.v), terms.lengths
    )
    # t=0: 0.2 * -15 = -3; t=1: 0.5 * 0.8 * 15 = 6
    assert wdr(no_model, gamma=GAMMA) == pytest.approx([3.0])


def test_counts_weigh_patients(two_trajectories):
    terms = two_trajectories
    counts = np.array([[2.0, 0.0], [0.0, 2.0], [1.0, 1.0]])
    # only A: t0 (0 - 1) + 3 = 2, t1 (15 - 2) + 4 = 17 -> 2 + 8.5; only B: -15 - 5 + 6 = -14
    assert wdr(terms, counts, gamma=GAMMA) == pytest.approx([10.5, -14.0, 6.5])
    assert wis(terms, counts, gamma=GAMMA) == pytest.approx([7.5, -15.0, 3.0])
    assert observed_value(terms, counts, gamma=GAMMA) == pytest.approx([7.5, -15.0, -3.75])


def random_terms(lengths, ratio_scale=1.0, seed=0):
    rng = np.random.default_rng(seed)
    layout = StepLayout.from_episode_ids(np.repeat(np.arange(len(lengths)), lengths))
    rows = len(layout.row_step)
    rewards, q, v = rng.normal(size=rows), rng.normal(size=rows), rng.normal(size=rows)
    pi_b, pi_e = rng.uniform(0.05, 1, size=rows), rng.uniform(0.05, 1, size=rows)
    return OffPolicyTerms.from_rows(layout, rewards, pi_e * ratio_scale, pi_b, q, v)


def test_weighted_estimators_ignore_a_common_scale_and_survive_huge_products():
    # equal lengths: scaling every ratio by 1e3 scales each step's weights by a common 1e3^t
    # (products up to 1e54, which the log-space weights handle) and must change nothing
    equal = [18] * 30
    for estimator in (wis, per_horizon_wis, wdr):
        assert estimator(random_terms(equal, 1e3)) == pytest.approx(estimator(random_terms(equal)), rel=1e-9)
    # unequal lengths: only per-horizon WIS normalises within stays of one length
    unequal = np.random.default_rng(1).integers(1, 19, size=40)
    assert per_horizon_wis(random_terms(unequal, 1e3)) == pytest.approx(
        per_horizon_wis(random_terms(unequal))
    )
    assert wis(random_terms(unequal, 1e3)) != pytest.approx(wis(random_terms(unequal)))


def test_equal_weights_give_the_observed_value_and_full_ess():
    layout = StepLayout.from_episode_ids(np.array([1, 1, 1, 2, 2, 3]))
    rewards = np.array([0, 0, 15.0, 0, -15.0, 15.0])
    same = np.full(6, 0.3)
    terms = OffPolicyTerms.from_rows(layout, rewards, same, same)
    assert wis(terms) == pytest.approx(observed_value(terms))
    assert wdr(terms) == pytest.approx(observed_value(terms))
    assert effective_sample_size(trajectory_weights(terms)) == pytest.approx(3.0)


def test_effective_sample_size():
    assert effective_sample_size(np.array([1.0, 0.0, 0.0])) == pytest.approx(1.0)
    assert effective_sample_size(np.array([0.5, 0.5, 0.0, 0.0])) == pytest.approx(2.0)


def literal_wdr(rewards, ratios, q, v, lengths, gamma):
    """Eq. 14 written out with loops over stays and steps, on ragged lists (no padding)."""
    n, horizon = len(lengths), max(lengths)
    rho = np.ones((n, horizon + 1))  # rho[i, t + 1]: product up to step t; rho[i, 0] = 1
    for i in range(n):
        for t in range(horizon):
            rho[i, t + 1] = rho[i, t] * (
                ratios[i][t] if t < lengths[i] else 1.0
            )  # finished: keeps its weight
    weights = rho / rho.sum(axis=0)  # normalised across stays at each step
    total = 0.0
    for i in range(n):
        for t in range(lengths[i]):
            total += gamma**t * (weights[i, t + 1] * (rewards[i][t] - q[i][t]) + weights[i, t] * v[i][t])
    return total


def test_vectorised_wdr_matches_eq_14_written_out_and_counts_match_duplicated_stays():
    rng = np.random.default_rng(5)
    lengths = rng.integers(1, 7, size=9)
    ragged = [[rng.normal(size=length).tolist() for length in lengths] for _ in range(3)]
    ratios = [rng.uniform(0.1, 3, size=length).tolist() for length in lengths]
    rewards, q, v = ragged
    layout = StepLayout.from_episode_ids(np.repeat(np.arange(9), lengths))
    terms = OffPolicyTerms.from_rows(
        layout,
        np.concatenate(rewards),
        np.concatenate(ratios),
        np.ones(lengths.sum()),
        np.concatenate(q),
        np.concatenate(v),
    )
    assert wdr(terms, gamma=0.9)[0] == pytest.approx(literal_wdr(rewards, ratios, q, v, lengths, 0.9))
    # a resample that draws stay 0 three times and drops stays 1 and 2 = the data with those rows
    counts = np.array([[3, 0, 0, 1, 1, 1, 1, 1, 1]], dtype=float)
    picked = [0, 0, 0, 3, 4, 5, 6, 7, 8]
    expected = literal_wdr(
        *([values[i] for i in picked] for values in (rewards, ratios, q, v)), lengths[picked], 0.9
    )
    assert wdr(terms, counts, gamma=0.9)[0] == pytest.approx(expected)


def two_step_mdp(pi_e_first, pi_e_second, q_model):
    """s0 -> a=0 (r 0) -> sA: a=0 pays 2, a=1 pays 0; s0 -> a=1 (r 1) -> sB: either pays 1. gamma 0.5.

    The data are the four logged stays (a0, a1) of a uniform physician, one each, so the empirical
    frequencies are the physician's probabilities exactly. `pi_e_first` = P_e(a=1 | s0),
    `pi_e_second` = P_e(a=0 | sA) (0.5 in sB); `q_model(state, action)` is the Q-hat."""
    stays = [(0, 0), (0, 1), (1, 0), (1, 1)]
    layout = StepLayout.from_episode_ids(np.repeat(np.arange(4), 2))
    pi_e = {"s0": [1 - pi_e_first, pi_e_first], "sA": [pi_e_second, 1 - pi_e_second], "sB": [0.5, 0.5]}
    rewards, ratio_e, q_logged, v = [], [], [], []
    for first, second in stays:
        later = "sA" if first == 0 else "sB"
        rewards += [float(first), (2.0 if second == 0 else 0.0) if later == "sA" else 1.0]
        for state, action in (("s0", first), (later, second)):
            ratio_e.append(pi_e[state][action])
            q_logged.append(q_model(state, action))
            v.append(sum(p * q_model(state, a) for a, p in enumerate(pi_e[state])))
    return OffPolicyTerms.from_rows(
        layout, np.array(rewards), np.array(ratio_e), np.full(8, 0.5), np.array(q_logged), np.array(v)
    )


def true_q(pi_e_first, pi_e_second):
    """Q of pi_e in the two-step MDP, gamma 0.5: V(sA) = 2 pi_e(0 | sA), V(sB) = 1."""
    value_a = 2 * pi_e_second
    table = {
        ("sA", 0): 2.0,
        ("sA", 1): 0.0,
        ("sB", 0): 1.0,
        ("sB", 1): 1.0,
        ("s0", 0): 0.0 + 0.5 * value_a,
        ("s0", 1): 1.0 + 0.5 * 1.0,
    }
    return lambda state, action: table[(state, action)]


def test_on_policy_wdr_dr_and_dm_on_the_true_q_equal_the_mean_return():
    # pi_e = pi_b = uniform: mean return (1 + 0 + 1.5 + 1.5) / 4 = 1 = V(s0) = 0.5 * 0.5 + 0.5 * 1.5
    terms = two_step_mdp(0.5, 0.5, true_q(0.5, 0.5))
    assert np.all(terms.ratios == 1.0)
    mean_return = observed_value(terms, gamma=0.5)[0]
    assert mean_return == pytest.approx(1.0)
    for estimator in (wdr, dr, direct_method, wis):
        assert estimator(terms, gamma=0.5)[0] == pytest.approx(mean_return)


def test_two_step_mdp_by_hand():
    # pi_e: a=1 in s0 w.p. 0.8, a=0 in sA w.p. 0.9. True value: V(sA) = 1.8, V(s0) = 0.2 * (0 + 0.9) + 0.8 * 1.5 = 1.38
    # whole-stay ratios 0.72, 0.08, 1.6, 1.6 (mean 1): WIS = (0.72 * 1 + 0 + 2 * 1.6 * 1.5) / 4 = 1.38
    exact = two_step_mdp(0.8, 0.9, true_q(0.8, 0.9))
    for estimator in (wis, wdr, dr, direct_method):
        assert estimator(exact, gamma=0.5)[0] == pytest.approx(1.38)
    # the doubly robust estimates need no model here (their weights are exact); DM is only as good as its model
    zero_model = two_step_mdp(0.8, 0.9, lambda state, action: 0.0)
    assert wdr(zero_model, gamma=0.5)[0] == pytest.approx(1.38)
    assert dr(zero_model, gamma=0.5)[0] == pytest.approx(1.38)
    assert direct_method(zero_model, gamma=0.5)[0] == 0.0
    # DR with the true Q has zero variance across stays: every stay's value is 1.38
    counts = np.eye(4) * 4
    assert dr(exact, counts, gamma=0.5) == pytest.approx([1.38] * 4)


def test_per_stay_clipping_by_hand(two_trajectories):
    # stay values with N w_t: A = 1.6 * (0 - 1) + 3 + 0.5 * (1.6 * 13 + 1.6 * 4) = 15, B = 0.4 * (-20) + 6 = -2
    assert wdr(two_trajectories, gamma=GAMMA) == pytest.approx([6.5])
    assert wdr(two_trajectories, gamma=GAMMA, clip=REWARD_BOUND) == pytest.approx([6.5])
    assert wdr(two_trajectories, gamma=GAMMA, clip=10.0) == pytest.approx([4.0])
    # WIS stay values: rho / mean rho * G = 1.6 * 7.5 = 12 and 0.4 * -15 = -6
    assert wis(two_trajectories, gamma=GAMMA, clip=10.0) == pytest.approx([2.0])


def test_weights_and_ess_per_estimator(two_trajectories):
    assert estimator_weights("wis", two_trajectories) == pytest.approx([0.8, 0.2])
    assert estimator_weights("wdr", two_trajectories) == pytest.approx([0.8, 0.2])
    assert estimator_weights("per_horizon_wis", two_trajectories) == pytest.approx(
        [0.5, 0.5]
    )  # one stay per length
    assert estimator_weights("dm", two_trajectories) == pytest.approx([0.5, 0.5])
    assert effective_sample_size(estimator_weights("dr", two_trajectories)) == pytest.approx(1 / 0.68)
    with pytest.raises(ValueError, match="estimator"):
        estimator_weights("ips", two_trajectories)


def test_per_horizon_wis_is_undefined_where_a_horizon_has_no_weight():
    # B (the only 1-step stay) has ratio 0: its horizon's WIS is undefined, unless B is not drawn
    layout = StepLayout.from_episode_ids(np.array([7, 7, 9]))
    terms = OffPolicyTerms.from_rows(
        layout, np.array([0.0, 15.0, -15.0]), np.array([0.4, 0.3, 0.0]), np.array([0.2, 0.3, 0.2])
    )
    values = per_horizon_wis(terms, np.array([[1.0, 1.0], [2.0, 0.0]]), gamma=GAMMA)
    assert np.isnan(values[0]) and values[1] == pytest.approx(7.5)
    assert estimator_weights("per_horizon_wis", terms) == pytest.approx([1.0, 0.0])
