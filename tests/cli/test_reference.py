"""docs/cli.md is written from the commands and config models: it must be current."""

from cli.reference import REFERENCE, main, render


def test_the_reference_is_current():
    assert main(["--check"]) == 0, "docs/cli.md is stale: run `python -m cli.reference`"


def test_the_reference_lists_every_flag_with_its_generated_default():
    text = render()
    assert "| `--algo` | `algo` | d3qn-ec |" in text  # TrainPolicyConfig.algo's key and default
    # a nested field, EvaluateConfig.behaviour.n_neighbors
    assert "| `--n-neighbors` | `behaviour.n_neighbors` | auto |" in text
    assert "### `[preprocess.hand_reward]`" in text and "| `c0` | -0.025 |" in text
    assert REFERENCE.name == "cli.md"
