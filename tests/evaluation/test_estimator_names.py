"""The estimators' names, which evaluate's config lists without importing them, are the registry's."""

from sepsis_rl.evaluation.config import ESTIMATOR_NAMES, MODEL_ESTIMATORS
from sepsis_rl.evaluation.estimators import ESTIMATORS


def test_the_light_names_are_the_estimators_in_their_order():
    assert tuple(ESTIMATORS) == ESTIMATOR_NAMES
    assert set(MODEL_ESTIMATORS) <= set(ESTIMATORS)
