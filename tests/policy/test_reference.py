"""The observation rule's doses at its thresholds, read in raw units through the transform."""

from types import SimpleNamespace

import numpy as np

from sepsis_rl.policy.reference import ObservationRule

# a transform whose normalisation is the identity on the three features the rule reads
IDENTITY = SimpleNamespace(
    features=["MeanBP", "cumulated_balance", "PaO2_FiO2"],
    kinds=["linear"] * 3,
    means=[0.0] * 3,
    stds=[1.0] * 3,
)


def test_fluid_below_map_70_with_room_and_oxygenation_vasopressor_below_62():
    rule = ObservationRule(IDENTITY)
    states = np.array(
        [
            [65.0, 0.0, 200.0],  # low MAP, room for fluid: iv bin 4, no vasopressor
            [60.0, 0.0, 200.0],  # lower still: iv bin 4, vaso bin 2
            [80.0, 0.0, 200.0],  # MAP fine: the maintenance iv bin 1
            [65.0, 5000.0, 200.0],  # balance over 4 L: no bolus
            [65.0, 0.0, 100.0],  # PaO2/FiO2 under 150: no bolus
        ]
    )
    # action = 5 * iv_bin + vaso_bin
    assert rule.greedy_action(states).tolist() == [20, 22, 5, 5, 5]
    assert rule.q_values(states) is None
    probabilities = rule.action_probabilities(states)
    assert probabilities.shape == (5, 25) and probabilities[1, 22] == 1.0 and probabilities.sum() == 5.0
