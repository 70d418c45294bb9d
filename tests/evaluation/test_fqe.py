"""Fitted Q evaluation recovers a Q-function known by hand; a fit stacked with others is the fit alone."""

import numpy as np
import pytest
import torch

from sepsis_rl.evaluation.config import FQEConfig
from sepsis_rl.evaluation.fqe import FittedQEvaluation, FQEMember, resampled_rows


def two_step_stays(n_stays, seed=0):
    """Stays of 2 steps; the state is (noise, step). Step 1 pays 1 for action 0, else 0; step 0 pays 0.
    Under pi_e = always action 0: Q(s_1, a) = [a == 0] and Q(s_0, a) = gamma * 1 for every a."""
    rng = np.random.default_rng(seed)
    step = np.tile([0.0, 1.0], n_stays)
    states = np.column_stack([rng.normal(size=2 * n_stays), step]).astype(np.float32)
    actions = rng.integers(0, 25, size=2 * n_stays)
    actions[::4] = 0  # a quarter of the logged actions are 0, so Q(s, 0) is well covered
    rewards = np.where((step == 1) & (actions == 0), 1.0, 0.0)
    done = step == 1
    always_zero = np.zeros((2 * n_stays, 25))
    always_zero[:, 0] = 1.0
    return states, actions, rewards, done, always_zero


def alone(rows, seed=0):
    """The members of one fit on `rows` training rows of policy 0."""
    return [FQEMember(0, np.arange(rows), seed)]


def test_fqe_recovers_the_hand_computed_q():
    states, actions, rewards, done, pi_e = two_step_stays(2000)
    config = FQEConfig(n_iterations=4, steps_per_iteration=150, hidden=32, batch_size=256)
    fqe = FittedQEvaluation(config, gamma=0.9).fit(states, actions, rewards, done, [pi_e], alone(len(states)))
    probe = np.array([[0.0, 0.0], [0.0, 1.0]], dtype=np.float32)
    q = fqe.q_values(probe)[0]
    assert fqe.q_values(probe).shape == (1, 2, 25)
    assert q[0].mean() == pytest.approx(0.9, abs=0.1)  # gamma * V(s_1), whatever a_0 was
    assert q[1, 0] == pytest.approx(1.0, abs=0.1)
    assert np.abs(q[1, 1:]).mean() < 0.1


def test_fqe_is_reproducible():
    states, actions, rewards, done, pi_e = two_step_stays(300)
    config = FQEConfig(n_iterations=2, steps_per_iteration=10, hidden=16, batch_size=128)
    first = (
        FittedQEvaluation(config).fit(states, actions, rewards, done, [pi_e], alone(600)).q_values(states[:5])
    )
    again = (
        FittedQEvaluation(config).fit(states, actions, rewards, done, [pi_e], alone(600)).q_values(states[:5])
    )
    assert np.array_equal(first, again)


def test_fqe_seeds_its_own_generators_and_leaves_torchs_global_one_alone():
    states, actions, rewards, done, pi_e = two_step_stays(300)
    config = FQEConfig(n_iterations=2, steps_per_iteration=10, hidden=16, batch_size=128)
    torch.manual_seed(1)
    before = torch.get_rng_state()
    first = (
        FittedQEvaluation(config)
        .fit(states, actions, rewards, done, [pi_e], alone(600, seed=3))
        .q_values(states[:5])
    )
    assert torch.equal(torch.get_rng_state(), before)  # the caller's random stream goes on undisturbed
    torch.manual_seed(2)  # another global state: the same fit, as it reads only its own seed
    again = (
        FittedQEvaluation(config)
        .fit(states, actions, rewards, done, [pi_e], alone(600, seed=3))
        .q_values(states[:5])
    )
    assert np.array_equal(first, again)


def test_resampled_rows_keep_whole_stays_in_step_order():
    lengths = np.array([2, 3, 1, 4])
    stay_of_row = np.repeat(np.arange(4), lengths)
    step_of_row = np.concatenate([np.arange(length) for length in lengths])
    rows = resampled_rows(lengths, np.random.default_rng(0))
    stays, steps = stay_of_row[rows], step_of_row[rows]
    starts = np.flatnonzero(steps == 0)
    assert len(starts) == 4  # as many stays as the data has, drawn with replacement
    for start, end in zip(starts, [*starts[1:], len(rows)]):
        stay = stays[start]
        assert np.array_equal(stays[start:end], np.full(lengths[stay], stay))  # the whole stay
        assert np.array_equal(steps[start:end], np.arange(lengths[stay]))  # in step order
    # over many resamples every stay is drawn once on average
    drawn = [stay_of_row[resampled_rows(lengths, np.random.default_rng(seed))] for seed in range(2000)]
    rows_per_stay = np.bincount(np.concatenate(drawn), minlength=4) / 2000
    assert rows_per_stay == pytest.approx(lengths, rel=0.1)


@pytest.fixture
def torch_threads():
    """Sets torch's thread count for one test and restores it after."""
    before = torch.get_num_threads()
    yield torch.set_num_threads
    torch.set_num_threads(before)


@pytest.mark.parametrize("threads", [1, 2])
def test_a_fit_stacked_with_others_is_the_fit_alone(threads, torch_threads):
    """Members of other policies, rows and seeds share the network and change no member's fit, to the
    bit, with one torch thread or two."""
    torch_threads(threads)
    states, actions, rewards, done, always_zero = two_step_stays(400)
    uniform = np.full_like(always_zero, 1 / 25)
    lengths = np.full(400, 2)
    members = [
        FQEMember(0, np.arange(len(states)), 0),
        FQEMember(1, np.arange(len(states)), 0),  # another policy, the same seed and rows
        FQEMember(1, resampled_rows(lengths, np.random.default_rng(1)), 1),
        FQEMember(0, resampled_rows(lengths, np.random.default_rng(2)), 2),
    ]
    config = FQEConfig(n_iterations=3, steps_per_iteration=40, hidden=16, batch_size=128)
    data = (states, actions, rewards, done, [always_zero, uniform])
    stacked = FittedQEvaluation(config).fit(*data, members).q_values(states)
    for index, member in enumerate(members):
        assert np.array_equal(
            stacked[index], FittedQEvaluation(config).fit(*data, [member]).q_values(states)[0]
        )
    # and the members differ from each other: the test would see one member's fit given to another
    for first, second in ((0, 1), (1, 2), (0, 3)):
        assert np.abs(stacked[first] - stacked[second]).max() > 1e-3
