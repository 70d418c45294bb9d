"""The learners' names, which the config models and the CLI read without torch, are the registry's."""

from sepsis_rl.policy import ALGORITHM_NAMES
from sepsis_rl.policy.registry import ALGORITHMS


def test_the_light_names_are_the_registrys_learners_in_its_order():
    assert tuple(ALGORITHMS) == ALGORITHM_NAMES
    assert all(cls.algo == name for name, cls in ALGORITHMS.items())
