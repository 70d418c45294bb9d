import pytest

from sepsis_rl.config import Seeds, StrictConfig, build_config
from sepsis_rl.errors import ParameterError, UserInputError


class ExampleConfig(StrictConfig):
    steps: int = 10
    learning_rate: float = 1e-3
    name: str = "default"


def test_flags_override_file_which_overrides_defaults(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('steps = 20\nname = "from-file"\n')
    config = build_config(ExampleConfig, path, steps=30, name=None)
    assert (config.steps, config.name, config.learning_rate) == (30, "from-file", 1e-3)


def test_section_of_file_is_read(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[train]\nsteps = 7\n")
    assert build_config(ExampleConfig, path, section="train").steps == 7


def test_unknown_key_is_an_error_naming_the_key_and_file(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("stepz = 3\n")
    with pytest.raises(UserInputError, match=r"c\.toml: stepz: unknown key"):
        build_config(ExampleConfig, path)


def test_bad_value_and_bad_toml_and_missing_file(tmp_path):
    with pytest.raises(UserInputError, match="steps"):
        build_config(ExampleConfig, None, steps="many")
    broken = tmp_path / "broken.toml"
    broken.write_text("steps = [")
    with pytest.raises(UserInputError, match="not valid TOML"):
        build_config(ExampleConfig, broken)
    with pytest.raises(UserInputError, match="not found"):
        build_config(ExampleConfig, tmp_path / "absent.toml")


def test_missing_required_value_names_the_parameter():
    class NeedsPolicy(StrictConfig):
        policy_folder: str

    with pytest.raises(ParameterError, match="^policy_folder: required") as raised:
        build_config(NeedsPolicy, None)
    assert raised.value.problems[0][0] == "policy_folder"


def test_bad_given_value_names_the_parameter_and_a_bad_file_value_names_file_and_key(tmp_path):
    with pytest.raises(ParameterError, match=r"^learning_rate: "):
        build_config(ExampleConfig, None, learning_rate="fast")
    path = tmp_path / "c.toml"
    path.write_text('learning_rate = "fast"\n')
    with pytest.raises(UserInputError, match=r"c\.toml: learning_rate: "):
        build_config(ExampleConfig, path)


def test_a_given_table_sets_only_its_own_keys_of_the_files_table(tmp_path):
    class Inner(StrictConfig):
        k: int = 1
        floor: float = 0.5

    class Outer(StrictConfig):
        inner: Inner = Inner()

    path = tmp_path / "c.toml"
    path.write_text("[inner]\nfloor = 0.25\n")
    config = build_config(Outer, path, inner={"k": 7})
    assert (config.inner.k, config.inner.floor) == (7, 0.25)


def test_seeds_parse_from_commas_in_one_place():
    class WithSeeds(StrictConfig):
        seeds: Seeds = [0]

    assert build_config(WithSeeds, None, seeds="3, 1,2").seeds == [3, 1, 2]
    assert build_config(WithSeeds, None, seeds=4).seeds == [4]
    with pytest.raises(ParameterError, match=r"^seeds: 'x' is not a seed; .* e\.g\. 0,1,2$"):
        build_config(WithSeeds, None, seeds="0,x")
    with pytest.raises(ParameterError, match=r"^seeds: '0-9' is not a seed"):
        build_config(WithSeeds, None, seeds="0-9")
    with pytest.raises(ParameterError, match=r"^seeds: item 1: Input should be greater than or equal to 0"):
        build_config(WithSeeds, None, seeds="0,-1")


def test_every_discount_has_one_bound():
    """gamma in (0, 1) for every learner, the simulate stage and the simulator's rollout alike."""
    from pipelines.stages.config import SimulateConfig
    from sepsis_rl.cohort.simulator import rollout
    from sepsis_rl.maze.config import SACConfig
    from sepsis_rl.policy.bcq import BCQConfig
    from sepsis_rl.policy.cql import CQLConfig
    from sepsis_rl.policy.d3qn import D3QNConfig
    from sepsis_rl.policy.d3qn_ec import D3QNECConfig
    from sepsis_rl.policy.fqi_rf import FQIForestConfig
    from sepsis_rl.policy.tabular_q import TabularQConfig

    models = (SACConfig, D3QNConfig, BCQConfig, CQLConfig, D3QNECConfig, FQIForestConfig, TabularQConfig)
    for model in (*models, SimulateConfig):
        assert build_config(model, gamma=0.999).gamma == 0.999
        for outside in (0.0, 1.0, 1.5):
            with pytest.raises(ParameterError, match=rf"^gamma: must be in \(0, 1\), got {outside}$"):
                build_config(model, gamma=outside)
    with pytest.raises(ParameterError, match=r"^gamma: must be in \(0, 1\), got 1$"):
        rollout("random", 2, 0, gamma=1)


def test_a_renamed_key_names_its_new_spelling(tmp_path):
    from sepsis_rl.policy.d3qn_ec import D3QNECConfig

    path = tmp_path / "c.toml"
    path.write_text("n_neighbours = 3\n")
    with pytest.raises(UserInputError) as raised:
        build_config(D3QNECConfig, path)
    assert str(raised.value) == f"{path}: n_neighbours: unknown key; it is now `n_neighbors`"
