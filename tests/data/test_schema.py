import pytest

from sepsis_rl.data.schema import REWARD_MODEL_OF, REWARD_NAMES, reward_column, state_column, state_columns
from sepsis_rl.errors import UserInputError


def test_reward_names_map_to_columns():
    assert reward_column("rrd-unbiased") == "reward_rrd_unbiased"
    assert reward_column("terminal") == "reward_terminal"
    with pytest.raises(UserInputError, match="^reward: "):
        reward_column("sparse")


def test_every_learned_reward_comes_from_a_registered_reward():
    assert set(REWARD_MODEL_OF) <= set(REWARD_NAMES)


def test_state_columns_are_the_prefixed_ones_in_table_order():
    assert state_column("HR") == "s_HR"
    assert state_columns(["icustayid", "s_b", "sofa", "s_a", "action"]) == ["s_b", "s_a"]
