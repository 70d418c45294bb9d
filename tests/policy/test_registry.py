"""The learners' names, which the config models and the CLI read without torch, are the registry's."""

import json

import pytest

from sepsis_rl.errors import UserInputError
from sepsis_rl.policy import ALGORITHM_NAMES
from sepsis_rl.policy.fqi_rf import FittedQIterationForest, FQIForestConfig
from sepsis_rl.policy.registry import ALGORITHMS, load_policy


def test_the_light_names_are_the_registrys_learners_in_its_order():
    assert tuple(ALGORITHMS) == ALGORITHM_NAMES
    assert all(cls.algo == name for name, cls in ALGORITHMS.items())


def test_a_saved_policy_with_a_renamed_key_is_told_the_new_key(tmp_path, chain_transitions):
    config = FQIForestConfig(n_trees=2, iterations=1, n_clusters=2)
    folder = FittedQIterationForest(config).fit(chain_transitions, 4).save(tmp_path / "policy")
    description = json.loads((folder / "config.json").read_text())
    description["config"]["support_clusters"] = description["config"].pop("n_clusters")
    (folder / "config.json").write_text(json.dumps(description))
    with pytest.raises(UserInputError) as raised:
        load_policy(folder)
    assert str(raised.value) == (
        f"{folder / 'config.json'}: support_clusters: unknown key; it is now `n_clusters`"
    )
