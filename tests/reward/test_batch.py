import numpy as np
import pytest

from sepsis_rl.errors import UserInputError
from sepsis_rl.reward.batch import TrajectoryBatch


def test_from_flat_pads_and_flatten_restores_row_order():
    episode_ids = np.array([7, 7, 7, 3, 9, 9])
    states = np.arange(12, dtype=np.float32).reshape(6, 2)
    actions = np.array([1, 2, 3, 4, 5, 6])
    batch = TrajectoryBatch.from_flat(episode_ids, states, actions)
    assert batch.lengths.tolist() == [3, 1, 2]
    assert batch.states.shape == (3, 3, 2) and batch.actions.dtype == np.int64
    assert batch.mask.tolist() == [[True, True, True], [True, False, False], [True, True, False]]
    assert batch.actions[1].tolist() == [4, 0, 0]
    np.testing.assert_array_equal(batch.flatten(batch.actions), actions)
    np.testing.assert_array_equal(batch.flatten(batch.states), states)


def test_continuous_actions_are_float():
    batch = TrajectoryBatch.from_flat(np.array([1, 1]), np.zeros((2, 3)), np.ones((2, 2)))
    assert batch.actions.shape == (1, 2, 2) and batch.actions.dtype == np.float32 and not batch.discrete


def test_rows_of_an_episode_that_are_not_contiguous_are_a_user_error():
    with pytest.raises(UserInputError, match="episode 1 .*row 2"):
        TrajectoryBatch.from_flat(np.array([1, 2, 1]), np.zeros((3, 1)), np.zeros(3, dtype=int))


def test_subset_trims_to_the_longest_chosen():
    batch = TrajectoryBatch.from_flat(np.array([1, 1, 1, 2]), np.zeros((4, 1)), np.zeros(4, dtype=int))
    assert batch.subset(np.array([1])).states.shape == (1, 1, 1)
