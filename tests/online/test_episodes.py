"""The episode replay: trajectories out, rewards back in, whole-episode FIFO."""

import numpy as np

from sepsis_rl.online.episodes import EpisodeReplay


def add(replay, episode_id, length, terminated=True):
    """An episode whose observations carry (episode_id, step) so rows can be traced."""
    steps = np.arange(length, dtype=np.float32)
    observations = np.stack([np.full(length, episode_id, np.float32), steps], axis=1)
    actions = np.stack([steps / 10, -steps / 10], axis=1)
    rewards = np.zeros(length, np.float32)
    rewards[-1] = -episode_id
    return replay.add_episode(
        observations, actions, rewards, observations + 1, terminated, float(-episode_id)
    )


def test_trajectories_and_rewards_round_trip():
    replay = EpisodeReplay(capacity=100, obs_dim=2, action_dim=2)
    add(replay, 1, 3)
    add(replay, 2, 5, terminated=False)
    batch = replay.trajectories()
    assert batch.lengths.tolist() == [3, 5] and batch.states.shape == (2, 5, 2) and not batch.discrete
    np.testing.assert_array_equal(batch.states[0, :3, 1], [0, 1, 2])
    np.testing.assert_array_equal(batch.states[0, 3:], 0)  # padding
    np.testing.assert_array_equal(batch.actions[1, :, 0], np.arange(5, dtype=np.float32) / 10)
    # terminal only on the last step of an episode that ended at the goal, never on a time-out
    np.testing.assert_array_equal(replay.terminals[:8], [0, 0, 1, 0, 0, 0, 0, 0])
    replay.set_rewards(np.arange(10, dtype=np.float32).reshape(2, 5), episodes=np.array([0, 1]))
    np.testing.assert_array_equal(replay.rewards[:8], [0, 1, 2, 5, 6, 7, 8, 9])  # padding not written
    replay.set_rewards(np.full((1, 3), -1.0), episodes=np.array([0]))
    np.testing.assert_array_equal(replay.rewards[:8], [-1, -1, -1, 5, 6, 7, 8, 9])


def test_full_buffer_drops_the_oldest_whole_episodes():
    replay = EpisodeReplay(capacity=20, obs_dim=2, action_dim=2)
    for episode_id in range(1, 6):
        add(replay, episode_id, 4)  # 5 episodes fill the 20 rows exactly
    add(replay, 6, 3)
    assert replay.size <= 20
    batch = replay.trajectories()
    kept_ids = batch.states[:, 0, 0].tolist()
    assert kept_ids == sorted(kept_ids) and kept_ids[-1] == 6 and 1 not in kept_ids
    for index, episode_id in enumerate(kept_ids):  # every kept episode is intact
        np.testing.assert_array_equal(batch.states[index, : batch.lengths[index], 0], episode_id)
        assert replay.episodic_returns[index] == -episode_id


def test_sample_draws_stored_transitions_only():
    replay = EpisodeReplay(capacity=1000, obs_dim=2, action_dim=2)
    add(replay, 7, 4)
    obs, actions, rewards, next_obs, terminals = replay.sample(256, np.random.default_rng(0))
    assert (obs[:, 0] == 7).all() and set(obs[:, 1].tolist()) == {0, 1, 2, 3}
    np.testing.assert_array_equal(next_obs, obs + 1)
    np.testing.assert_array_equal(terminals, obs[:, 1] == 3)


def test_best_episodes_and_sampling_from_them():
    replay = EpisodeReplay(capacity=100, obs_dim=2, action_dim=2)
    for episode_id in (3, 1, 2, 5):
        add(replay, episode_id, 3)  # returns -3, -1, -2, -5
    best = replay.best_episodes(2)
    assert best.tolist() == [1, 2]
    obs = replay.sample(200, np.random.default_rng(0), episodes=best)[0]
    assert set(obs[:, 0].tolist()) == {1, 2}


def test_discrete_actions_and_state_change():
    """Discrete actions come back as [N,T] int64; with_state_change gives [s, s - s'] per step."""
    replay = EpisodeReplay(capacity=50, obs_dim=2, action_dim=None)
    observations = np.arange(6, dtype=np.float32).reshape(3, 2)
    replay.add_episode(observations, np.array([2, 0, 1]), np.zeros(3), observations + 1, True, 1.0)
    batch = replay.trajectories()
    assert batch.discrete and batch.actions.dtype == np.int64 and batch.actions.tolist() == [[2, 0, 1]]
    changed = replay.trajectories(with_state_change=True).states
    np.testing.assert_array_equal(changed[0, :, :2], observations)
    np.testing.assert_array_equal(changed[0, :, 2:], -1.0)


def test_gamma_return_of_a_three_step_episode():
    from sepsis_rl.online.credit import gamma_return_rewards

    np.testing.assert_allclose(gamma_return_rewards(3, 2.0, 0.99), [2 * 0.99**2, 2 * 0.99, 2.0])


def test_trajectory_source_pads_only_the_episodes_asked_for():
    replay = EpisodeReplay(capacity=100, obs_dim=2, action_dim=2)
    for episode_id, length in ((1, 3), (2, 9), (3, 2)):
        add(replay, episode_id, length)
    source = replay.trajectory_source(with_state_change=True)
    assert source.lengths.tolist() == [3, 9, 2]
    picked = source.subset(np.array([2, 0]))
    assert picked.states.shape == (2, 3, 4)  # cut to the longer of the two, not the store's 9
    np.testing.assert_array_equal(
        picked.states, replay.trajectories(np.array([2, 0]), with_state_change=True).states
    )
