import numpy as np
import torch
from sklearn.ensemble import RandomForestRegressor

from sepsis_rl.policy.fqi_rf import FittedQIterationForest, FQIForestConfig, forest_arrays, predict_forest
from sepsis_rl.policy.registry import load_policy

from .conftest import GOOD_ACTION, through_a_file


def test_array_walk_predicts_as_scikit_learn():
    rng = np.random.default_rng(0)
    inputs = rng.normal(size=(400, 5))
    forest = RandomForestRegressor(n_estimators=7, min_samples_leaf=3, random_state=0).fit(
        inputs, inputs[:, 0] ** 2
    )
    probe = rng.normal(size=(300, 5))
    arrays = {name: tensor.numpy() for name, tensor in forest_arrays(forest).items()}
    np.testing.assert_allclose(predict_forest(arrays, probe), forest.predict(probe), rtol=1e-12, atol=1e-12)


def test_fqi_learns_the_chain_and_reloads_without_pickle(chain_transitions, tmp_path):
    policy = FittedQIterationForest(FQIForestConfig(n_trees=10, iterations=3, min_samples_leaf=5)).fit(
        chain_transitions, n_actions=4
    )
    states = np.array([[1.0, 0.0], [0.0, 1.0]], dtype=np.float32)
    q = policy.q_values(states)
    assert policy.greedy_action(states[:1])[0] == GOOD_ACTION
    np.testing.assert_allclose(q[0, GOOD_ACTION], 0.99 * 15, atol=1e-6)
    np.testing.assert_allclose(load_policy(policy.save(tmp_path / "fqi")).q_values(states), q)


def test_resume_refits_the_forests_of_an_uninterrupted_run(cohort_transitions):
    config = FQIForestConfig(n_trees=5, iterations=4, min_samples_leaf=5)
    checkpoints = []
    uninterrupted = FittedQIterationForest(config, seeds=[3]).fit(
        cohort_transitions, on_checkpoint=checkpoints.append
    )
    assert [state["step"] for state in checkpoints] == [
        1,
        2,
        3,
    ]  # none after the last: the forest is the result
    assert checkpoints[1]["targets"].dtype == torch.float64 and len(checkpoints[1]["targets"]) == len(
        cohort_transitions
    )
    resumed = FittedQIterationForest(config, seeds=[3]).fit(
        cohort_transitions, resume_from=through_a_file(checkpoints[1])
    )
    for name, array in uninterrupted.arrays_.items():
        assert np.array_equal(array, resumed.arrays_[name]), name
    assert resumed.curve_ == uninterrupted.curve_


def test_checkpoint_every_spaces_the_checkpoints(cohort_transitions):
    checkpoints = []
    config = FQIForestConfig(n_trees=2, iterations=5, checkpoint_every=2)
    FittedQIterationForest(config).fit(cohort_transitions, on_checkpoint=checkpoints.append)
    assert [state["step"] for state in checkpoints] == [2, 4]
