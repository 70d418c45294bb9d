import numpy as np
import pytest

from sepsis_rl.errors import UserInputError
from sepsis_rl.features.splits import split_stays


def test_each_stay_in_exactly_one_split_stratified_by_outcome():
    stays = np.arange(1000, 2000)
    died = (stays % 5 == 0).astype(int)  # 20% mortality
    splits = split_stays(stays, died, (0.7, 0.1, 0.2), seed=3)
    together = np.concatenate(list(splits.values()))
    assert sorted(together.tolist()) == stays.tolist()
    assert [len(splits[name]) for name in ("train", "val", "test")] == [700, 100, 200]
    for ids in splits.values():
        assert died[np.isin(stays, ids)].mean() == pytest.approx(0.2)


def test_same_seed_same_split_other_seed_other_split():
    stays, died = np.arange(200), np.arange(200) % 2
    first = split_stays(stays, died, (0.7, 0.1, 0.2), seed=1)
    assert all(np.array_equal(first[k], split_stays(stays, died, (0.7, 0.1, 0.2), seed=1)[k]) for k in first)
    assert not np.array_equal(first["train"], split_stays(stays, died, (0.7, 0.1, 0.2), seed=2)["train"])


def test_fractions_must_sum_to_one():
    with pytest.raises(UserInputError, match="sum to 1"):
        split_stays(np.arange(10), np.zeros(10), (0.5, 0.1, 0.1), seed=0)
