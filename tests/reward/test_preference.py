import io

import numpy as np
import pytest
import torch

from sepsis_rl.config import build_config
from sepsis_rl.errors import UserInputError
from sepsis_rl.reward import preference
from sepsis_rl.reward.batch import TrajectoryBatch
from sepsis_rl.reward.config import PreferenceConfig
from sepsis_rl.reward.labels import BAD, GOOD, class_weights
from sepsis_rl.reward.preference import PreferenceRewardModel, length_normalised, pack_rows

SMALL = dict(embed_dim=16, feedforward_dim=32, n_layers=2)


def random_batch(rng, n_trajectories, max_length, state_dim=3, n_actions=5, min_length=1):
    lengths = rng.integers(min_length, max_length + 1, n_trajectories)
    mask = np.arange(max_length)[None, :] < lengths[:, None]
    states = (rng.normal(size=(n_trajectories, max_length, state_dim)) * mask[..., None]).astype(np.float32)
    actions = rng.integers(0, n_actions, (n_trajectories, max_length)) * mask
    return TrajectoryBatch(states, actions, lengths)


def untrained_model(batch, seed=0, **config):
    """A model with random weights: fit for one step so the network and trajectory space exist."""
    model = PreferenceRewardModel(PreferenceConfig(steps=1, seed=seed, **{**SMALL, **config}), 5)
    return model.fit(batch, np.linspace(-15, 15, batch.n_trajectories))


def test_relabel_is_eq_11_on_a_hand_case():
    batch = TrajectoryBatch(np.zeros((2, 2, 1), np.float32), np.zeros((2, 2), np.int64), np.array([2, 1]))
    model = untrained_model(batch)
    probabilities = np.array([[[0.5, 0.3, 0.2], [0.9, 0.05, 0.05]], [[0.1, 0.1, 0.8], [0, 0, 0]]])
    model.predict_proba = lambda _: probabilities
    # returns 15 (good) and -15 (bad) in the space [-15, 15]: r_t = R_ep * P(y | tau_1:t)
    assert model.labels(np.array([15.0, -15.0])).tolist() == [GOOD, BAD]
    np.testing.assert_allclose(model.relabel(batch, np.array([15.0, -15.0])), [[7.5, 13.5], [-12.0, 0.0]])


def test_length_normalised_relabel_sums_to_r_ep_times_the_trajectory_probability_on_a_hand_case():
    batch = TrajectoryBatch(np.zeros((2, 2, 1), np.float32), np.zeros((2, 2), np.int64), np.array([2, 1]))
    model = untrained_model(batch)
    model.predict_proba = lambda _: np.array(
        [[[0.5, 0.3, 0.2], [0.9, 0.05, 0.05]], [[0.1, 0.1, 0.8], [0, 0, 0]]]
    )
    rewards = length_normalised(model.relabel(batch, np.array([15.0, -15.0])), batch.lengths)
    np.testing.assert_allclose(rewards, [[3.75, 6.75], [-12.0, 0.0]])  # [[7.5, 13.5], [-12, 0]] / T
    # summed: 15 * mean(0.5, 0.9) and -15 * 0.8, R_ep * P_traj(y | tau) of eq. 8
    np.testing.assert_allclose(rewards.sum(axis=1), [10.5, -12.0])


def test_the_default_favours_the_minority_once_by_the_draws_and_the_paper_twice():
    batch = random_batch(np.random.default_rng(6), 10, 4)
    returns = np.array([-15.0] + [15.0] * 9)  # one bad stay, nine good
    default = untrained_model(batch)
    data = default._training_data(batch, default.labels(returns))
    draw_probability = np.diff(np.r_[0.0, data["cumulative_sampling"]])
    assert draw_probability[0] == pytest.approx(0.5)  # the bad stay is drawn as often as the nine good ones
    assert data["loss_weights"].tolist() == [1.0, 1.0, 1.0]
    paper = untrained_model(batch, loss_weights="class")
    assert paper._training_data(batch, paper.labels(returns))["loss_weights"].tolist() == pytest.approx(
        [0.1, 0, 0.9]
    )
    by_the_loss = untrained_model(batch, sampling="uniform", loss_weights="class")
    cumulative = by_the_loss._training_data(batch, by_the_loss.labels(returns))["cumulative_sampling"]
    np.testing.assert_allclose(np.diff(np.r_[0.0, cumulative]), 0.1)


@pytest.mark.parametrize(
    "selection_metric, column, best",
    [
        ("log-loss", "val_log_loss", min),
        ("weighted-loss", "val_loss", min),
        ("macro-f1", "val_macro_f1", max),
    ],
)
def test_fit_keeps_the_weights_of_the_best_step_of_the_selection_metric(selection_metric, column, best):
    train, train_returns = early_action_data(0, 100)
    val, val_returns = early_action_data(1, 60)
    config = PreferenceConfig(
        steps=120, eval_every=20, learning_rate=3e-3, seed=0, selection_metric=selection_metric, **SMALL
    )
    model = PreferenceRewardModel(config, 5).fit(train, train_returns, val=(val, val_returns))
    values = [row[column] for row in model.history_]
    assert model.best_step_ == model.history_[values.index(best(values))]["step"]
    train_weights = class_weights(model.labels(train_returns))
    kept = model._validation_metrics(val, model.labels(val_returns), train_weights)
    assert kept[column] == pytest.approx(best(values))  # the kept weights are that step's


def test_causality_later_steps_never_change_earlier_rewards():
    rng = np.random.default_rng(0)
    batch = random_batch(rng, 4, 8, min_length=8)
    model = untrained_model(batch)
    returns = np.array([15.0, -15.0, 3.0, -2.0])
    before = model.relabel(batch, returns)
    for t in range(7):
        states, actions = batch.states.copy(), batch.actions.copy()
        states[:, t + 1 :] = rng.normal(size=states[:, t + 1 :].shape)
        actions[:, t + 1 :] = (actions[:, t + 1 :] + 1) % 5
        after = model.relabel(TrajectoryBatch(states, actions, batch.lengths), returns)
        np.testing.assert_allclose(after[:, : t + 1], before[:, : t + 1], atol=1e-6)
        assert not np.allclose(after[:, t + 1 :], before[:, t + 1 :], atol=1e-6)


def test_relabel_alone_or_in_a_padded_batch_is_the_same():
    rng = np.random.default_rng(1)
    batch = random_batch(rng, 9, 12)
    model = untrained_model(batch)
    returns = rng.uniform(-15, 15, 9)
    together = model.relabel(batch, returns)
    for i in range(9):
        alone = model.relabel(batch.subset(np.array([i])), returns[i : i + 1])
        np.testing.assert_allclose(alone[0], together[i, : batch.lengths[i]], atol=1e-6)
    assert (together[~batch.mask] == 0).all()


def own_label_rewards(model, batch, returns):
    """eq. 11 for returns of +-1 or +-15 at the ends of the model's space: +R is labelled good and
    -R bad, so r_t = R P(good | tau_1:t) or R P(bad | tau_1:t) (0 on padding)."""
    probabilities = model.predict_proba(batch)
    return returns[:, None] * np.where(
        returns[:, None] > 0, probabilities[..., GOOD], probabilities[..., BAD]
    )


def test_rewards_are_the_return_times_the_probability_of_the_trajectory_s_own_label():
    rng = np.random.default_rng(2)
    batch = random_batch(rng, 50, 6)
    model = untrained_model(batch)  # its space: [-15, 15]
    returns = np.where(rng.random(50) < 0.5, 15.0, -15.0)
    rewards = model.relabel(batch, returns)
    np.testing.assert_allclose(rewards, own_label_rewards(model, batch, returns), rtol=1e-6)
    # divided by T and summed: R_ep P_traj(y | tau) of eq. 8
    trajectory = model.predict_trajectory_proba(batch)
    own = np.where(returns > 0, trajectory[:, GOOD], trajectory[:, BAD])
    np.testing.assert_allclose(
        length_normalised(rewards, batch.lengths).sum(axis=1), returns * own, rtol=1e-5
    )


def early_action_data(seed, n_trajectories):
    """The label is decided by the action at step 1 alone: action 0 there -> survived (+15)."""
    rng = np.random.default_rng(seed)
    batch = random_batch(rng, n_trajectories, 8, min_length=3)
    returns = np.where(batch.actions[:, 1] == 0, 15.0, -15.0)
    return batch, returns


def test_learns_the_deciding_early_action_and_credits_that_step():
    train, train_returns = early_action_data(0, 300)
    val, val_returns = early_action_data(1, 200)
    config = PreferenceConfig(steps=300, eval_every=100, learning_rate=3e-3, seed=0, **SMALL)
    model = PreferenceRewardModel(config, 5).fit(train, train_returns, val=(val, val_returns))
    val_labels = model.labels(val_returns)
    majority = max(np.mean(val_labels == GOOD), np.mean(val_labels == BAD))
    accuracy = np.mean(model.predict_trajectory_proba(val).argmax(axis=1) == val_labels)
    assert majority < 0.85 and accuracy > majority + 0.1
    # P(y | tau_1:t) rises most at the deciding step t = 1 (index 1)
    probability_of_label = np.take_along_axis(model.predict_proba(val), val_labels[:, None, None], 2)[..., 0]
    rise = np.diff(probability_of_label[:, :3], axis=1).mean(axis=0)
    assert rise[0] > 0.2 and rise[0] > 5 * abs(rise[1])
    assert model.history_[-1]["val_loss"] < model.history_[0]["val_loss"]


def test_same_seed_same_numbers_and_state_dict_round_trip():
    train, returns = early_action_data(0, 60)
    config = PreferenceConfig(steps=20, eval_every=10, seed=3, **SMALL)
    first = PreferenceRewardModel(config, 5).fit(train, returns, val=(train, returns))
    second = PreferenceRewardModel(config, 5).fit(train, returns, val=(train, returns))
    assert first.history_ == second.history_
    buffer = io.BytesIO()
    torch.save(first.state_dict(), buffer)
    buffer.seek(0)
    loaded = PreferenceRewardModel.from_state_dict(torch.load(buffer, weights_only=True))
    np.testing.assert_allclose(loaded.relabel(train, returns), first.relabel(train, returns), atol=1e-6)


def test_partial_fit_continues_where_it_stopped_and_labels_against_the_given_space():
    train, returns = early_action_data(0, 100)
    config = PreferenceConfig(steps=1, seed=0, **SMALL)
    in_two = PreferenceRewardModel(config, 5).partial_fit(train, returns, 5).partial_fit(train, returns, 5)
    in_one = PreferenceRewardModel(config, 5).partial_fit(train, returns, 10)
    np.testing.assert_allclose(in_two.predict_proba(train), in_one.predict_proba(train), atol=1e-6)
    in_two.partial_fit(train, returns, 1, low=-45.0, high=45.0)
    assert in_two.labels(np.array([15.0, -15.0, 40.0])).tolist() == [1, 1, GOOD]  # z = 2/3, 1/3, 17/18


def test_continuous_actions():
    rng = np.random.default_rng(0)
    batch = TrajectoryBatch(
        rng.normal(size=(6, 5, 4)).astype(np.float32),
        rng.normal(size=(6, 5, 2)).astype(np.float32),
        np.array([5, 4, 3, 2, 1, 5]),
    )
    model = PreferenceRewardModel(PreferenceConfig(steps=3, **SMALL), 2, discrete=False)
    returns = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
    rewards = model.fit(batch, returns).relabel(batch, returns)
    np.testing.assert_allclose(rewards, own_label_rewards(model, batch, returns), rtol=1e-6)
    assert (rewards[~batch.mask] == 0).all()
    # the actions are read, causally: a new action at step 2 changes r_t from t = 2 on, not before
    actions = batch.actions.copy()
    actions[0, 2] += 3.0
    moved = model.relabel(TrajectoryBatch(batch.states, actions, batch.lengths), returns)
    np.testing.assert_array_equal(moved[:, :2], rewards[:, :2])
    np.testing.assert_array_equal(moved[1:], rewards[1:])
    assert (np.abs(moved[0, 2:] - rewards[0, 2:]) > 1e-6).all()


def test_config_rejects_unordered_thresholds_as_one_line():
    with pytest.raises(UserInputError, match=r"^eta1: 0.8 with eta2 0.55: need 0 <= eta1 < eta2"):
        build_config(PreferenceConfig, eta1=0.8, eta2=0.55)


def test_one_causal_pass_equals_recomputing_every_prefix():
    rng = np.random.default_rng(4)
    batch = random_batch(rng, 5, 7, min_length=7)
    model = untrained_model(batch)
    one_pass = model.predict_proba(batch)
    for t in range(1, 8):
        prefix = TrajectoryBatch(batch.states[:, :t], batch.actions[:, :t], np.full(5, t))
        np.testing.assert_allclose(model.predict_proba(prefix)[:, -1], one_pass[:, t - 1], atol=1e-6)


def test_pack_rows_is_first_fit_decreasing_without_overlap():
    lengths = np.array([5, 1, 3, 4, 2, 5])
    row, start = pack_rows(lengths, 5)
    # longest first, each into the first row with room: [5] [5] [4, 1] [3, 2]
    assert row.tolist() == [0, 2, 3, 2, 3, 1] and start.tolist() == [0, 4, 0, 0, 3, 0]
    used = np.zeros((row.max() + 1, 5), int)
    for r, s, n in zip(row, start, lengths):
        used[r, s : s + n] += 1
    assert (used == 1).all()


def test_packed_training_loss_equals_each_prefix_alone():
    rng = np.random.default_rng(5)
    batch = random_batch(rng, 12, 9)
    returns = np.linspace(-15, 15, 12)
    model = untrained_model(batch, loss_weights="class")  # eq. 10 with its weights w(y)
    model.network_.eval()  # no dropout: packed and one-by-one must agree
    data = model._training_data(batch, model.labels(returns))
    prefix_lengths = 1 + (rng.random(12) * batch.lengths).astype(np.int64)
    packed = model._loss(data, np.arange(12), prefix_lengths).item()
    labels, weights = model.labels(returns), data["class_weights"]
    alone = []
    for i, n in enumerate(prefix_lengths):
        prefix = TrajectoryBatch(batch.states[i : i + 1, :n], batch.actions[i : i + 1, :n], np.array([n]))
        alone.append(-weights[labels[i]] * np.log(model.predict_trajectory_proba(prefix)[0, labels[i]]))
    np.testing.assert_allclose(packed, np.mean(alone), rtol=1e-5)


def test_long_prefixes_in_causal_pairs_give_the_packed_loss(monkeypatch):
    rng = np.random.default_rng(6)
    batch = random_batch(rng, 12, 9)
    returns = np.linspace(-15, 15, 12)
    model = untrained_model(batch, loss_weights="class")
    model.network_.eval()  # no dropout: both ways of batching must agree
    data = model._training_data(batch, model.labels(returns))
    indices = rng.integers(0, 12, 7)  # odd: the last pair is a single prefix
    prefix_lengths = 1 + (rng.random(7) * batch.lengths[indices]).astype(np.int64)
    packed = model._loss(data, indices, prefix_lengths).item()
    monkeypatch.setattr(preference, "PACKED_UP_TO", 0)
    np.testing.assert_allclose(model._loss(data, indices, prefix_lengths).item(), packed, rtol=1e-5)


class CountingSource:
    """A TrajectorySource that records which trajectories a partial_fit asked for."""

    def __init__(self, batch):
        self.batch, self.asked = batch, []

    @property
    def lengths(self):
        return self.batch.lengths

    def subset(self, indices):
        self.asked.append(np.asarray(indices))
        return self.batch.subset(indices)


def test_partial_fit_reads_only_the_drawn_trajectories_and_learns_as_from_the_whole_batch():
    train, returns = early_action_data(0, 100)
    config = PreferenceConfig(steps=1, seed=0, batch_size=4, **SMALL)
    whole = PreferenceRewardModel(config, 5).partial_fit(train, returns, 3)
    source = CountingSource(train)
    drawn = PreferenceRewardModel(config, 5).partial_fit(source, returns, 3)
    np.testing.assert_allclose(drawn.predict_proba(train), whole.predict_proba(train), atol=1e-6)
    # one trajectory to build the network, then at most 3 steps x 4 draws
    assert [len(asked) for asked in source.asked][0] == 1 and 1 <= len(source.asked[1]) <= 12
