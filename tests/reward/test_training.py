import math

import torch
from torch import nn

from sepsis_rl.reward.config import RewardTrainingConfig
from sepsis_rl.reward.training import fit_with_early_stopping


def scripted_fit(
    metrics: dict[str, list[float]], selected: str, higher_is_better: bool = False, patience: int = 10
):
    """A one-weight network whose weight is the number of steps trained; `validate` returns the
    next value of each scripted metric."""
    network = nn.Linear(1, 1, bias=False)
    calls = iter(range(len(next(iter(metrics.values())))))

    def train_steps(n_steps: int) -> float:
        with torch.no_grad():
            network.weight += n_steps
        return 0.0

    def validate() -> dict[str, float]:
        index = next(calls)
        return {name: values[index] for name, values in metrics.items()}

    with torch.no_grad():
        network.weight.zero_()
    config = RewardTrainingConfig(
        steps=10 * len(next(iter(metrics.values()))), eval_every=10, patience=patience
    )
    history, best_step = fit_with_early_stopping(
        network, train_steps, validate, config, None, selected, higher_is_better
    )
    return network.weight.item(), history, best_step


# the class-weighted loss is best after 20 steps, the unweighted log-loss after 30, macro-F1 after 20 (tied at 30)
SCRIPT = {
    "val_loss": [3.0, 1.0, 2.0, 4.0],
    "val_log_loss": [0.5, 0.4, 0.3, 0.6],
    "val_macro_f1": [0.2, 0.6, 0.6, 0.5],
}


def test_the_step_kept_is_the_best_of_the_selected_metric_not_of_the_weighted_loss():
    weight, history, best_step = scripted_fit(SCRIPT, "val_log_loss")
    assert best_step == 30 and weight == 30  # the weights of step 30 were restored
    assert [row["step"] for row in history] == [10, 20, 30, 40]
    assert history[1] == {
        "step": 20,
        "train_loss": 0.0,
        "val_loss": 1.0,
        "val_log_loss": 0.4,
        "val_macro_f1": 0.6,
    }
    assert scripted_fit(SCRIPT, "val_loss")[2] == 20


def test_a_metric_to_maximise_keeps_its_first_best_step():
    weight, _, best_step = scripted_fit(SCRIPT, "val_macro_f1", higher_is_better=True)
    assert best_step == 20 and weight == 20


def test_patience_stops_after_that_many_validations_without_a_better_value():
    _, history, best_step = scripted_fit({"val_log_loss": [0.5, 0.6, 0.7, 0.4]}, "val_log_loss", patience=2)
    assert len(history) == 3 and best_step == 10


def test_nan_never_counts_as_better_and_without_a_number_the_last_weights_stay():
    assert scripted_fit({"val_log_loss": [math.nan, 0.5, math.nan]}, "val_log_loss")[2] == 20
    weight, _, best_step = scripted_fit({"val_log_loss": [math.nan, math.nan]}, "val_log_loss")
    assert best_step == 20 and weight == 20


def test_without_validation_it_trains_every_step():
    network = nn.Linear(1, 1)
    config = RewardTrainingConfig(steps=25, eval_every=10)
    history, best_step = fit_with_early_stopping(network, lambda n: 1.0, None, config)
    assert [row["step"] for row in history] == [10, 20, 25] and best_step == 25
    assert set(history[0]) == {"step", "train_loss"}
