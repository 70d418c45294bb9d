import pytest

from sepsis_rl.config import StrictConfig, build_config
from sepsis_rl.errors import UserInputError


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


def test_missing_required_value_names_the_flag():
    class NeedsPolicy(StrictConfig):
        policy_folder: str

    with pytest.raises(UserInputError, match="--policy-folder: required"):
        build_config(NeedsPolicy, None)


def test_bad_flag_value_names_the_flag_and_a_bad_file_value_names_file_and_key(tmp_path):
    with pytest.raises(UserInputError, match=r"^--learning-rate: "):
        build_config(ExampleConfig, None, learning_rate="fast")
    path = tmp_path / "c.toml"
    path.write_text('learning_rate = "fast"\n')
    with pytest.raises(UserInputError, match=r"c\.toml: learning_rate: "):
        build_config(ExampleConfig, path)
