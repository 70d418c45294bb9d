import os
import stat

from pipelines.run.artifacts import write_text
from sepsis_rl.policy.d3qn import D3QN, D3QNConfig


def test_saved_weights_get_the_same_file_mode_as_every_other_artifact(tmp_path, chain_transitions):
    transitions = chain_transitions
    folder = D3QN(D3QNConfig(steps=2, log_every=1), seeds=[0]).fit(transitions, 4).save(tmp_path / "policy")
    reference = write_text(tmp_path / "artifact.txt", "x")
    mode = stat.S_IMODE(os.stat(reference).st_mode)
    assert mode != 0o600  # not mkstemp's private mode
    for name in ("weights.pt", "config.json"):
        assert stat.S_IMODE(os.stat(folder / name).st_mode) == mode, name
