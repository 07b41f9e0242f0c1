"""LearnedWAM: its context is the last L observations and reset clears it; chunks are validated; bad checkpoint
files are one line."""

import numpy as np
import pytest
import torch
from tests.wam.learned.conftest import PROMPTS
from tests.wam.learned.test_train import _obs

from harnesswam.errors import HarnessError, UserError
from harnesswam.wam.base import WAM
from harnesswam.wam.learned.checkpoint import FORMAT, LoadedWAM, load
from harnesswam.wam.learned.policy import LearnedWAM


def test_it_is_a_wam_whose_context_holds_the_last_l_observations_until_reset(skill_ckpt) -> None:
    wam = LearnedWAM.load(skill_ckpt.checkpoint)
    assert isinstance(wam, WAM)
    with pytest.raises(HarnessError, match="before reset"):
        wam.infer(_obs())
    wam.reset(PROMPTS[0])
    length = wam.metadata["context"]
    seen = []
    for step in range(length + 2):
        wam.infer(_obs(step))
        seen.append(wam.context_length)
    assert seen == [min(i + 1, length) for i in range(length + 2)]
    wam.reset(PROMPTS[0])
    assert wam.context_length == 0


def test_the_chunk_depends_on_the_context_so_reset_changes_it(skill_ckpt) -> None:
    wam = LearnedWAM.load(skill_ckpt.checkpoint)
    wam.reset(PROMPTS[0])
    fresh = wam.infer(_obs(7)).actions
    for step in range(3):
        wam.infer(_obs(step))
    after = wam.infer(_obs(7)).actions
    wam.reset(PROMPTS[0])
    again = wam.infer(_obs(7)).actions
    assert not np.allclose(fresh, after) and np.allclose(fresh, again)


def test_joint_targets_past_the_limits_are_clipped_and_counted(skill_ckpt) -> None:
    loaded = load(skill_ckpt.checkpoint)
    wam = LearnedWAM(loaded)
    wam.reset(PROMPTS[1])
    hi = np.array([h for _, h in loaded.net.config.joint_limits])
    chunk = wam.infer(_obs(q=float(hi.max()) + 1.0))  # far past every upper limit
    assert chunk.info["clipped"] > 0
    assert np.allclose(chunk.actions[:, :7], np.broadcast_to(hi, (chunk.horizon, 7)))


def test_a_non_finite_chunk_is_refused(skill_ckpt) -> None:
    loaded = load(skill_ckpt.checkpoint)
    with torch.no_grad():
        loaded.net.head.bias.fill_(float("nan"))
    wam = LearnedWAM(loaded)
    wam.reset(PROMPTS[1])
    with pytest.raises(HarnessError, match="non-finite"):
        wam.infer(_obs())


def test_a_wrong_q_shape_names_it(skill_ckpt) -> None:
    wam = LearnedWAM.load(skill_ckpt.checkpoint)
    wam.reset(PROMPTS[1])
    obs = _obs()
    with pytest.raises(UserError, match=r"shape \(7,\)"):
        wam.infer(type(obs)(obs.agent_rgb, obs.wrist_rgb, np.zeros(6), 1.0, 0))


@pytest.mark.parametrize(
    ("content", "words"),
    [
        (b"not a torch file", "not a readable torch file"),
        ({"format": "harnesswam.progress/v1"}, "format is 'harnesswam.progress/v1'"),
        ({"format": FORMAT}, "'model_config' is missing"),
    ],
)
def test_bad_checkpoint_files_are_one_line(tmp_path, content, words) -> None:
    path = tmp_path / "bad.pt"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        torch.save(content, path)
    with pytest.raises(UserError) as err:
        LearnedWAM.load(path)
    message = str(err.value)
    assert words in message and "\n" not in message and "weights_only" not in message
    with pytest.raises(UserError, match="not found"):
        LearnedWAM.load(tmp_path / "missing.pt")


def test_mismatched_weights_are_named(skill_ckpt, tmp_path) -> None:
    raw = torch.load(skill_ckpt.checkpoint, weights_only=True)
    raw["state_dict"].pop("head.bias")
    torch.save(raw, tmp_path / "cut.pt")
    with pytest.raises(UserError, match="state_dict does not hold the weights"):
        load(tmp_path / "cut.pt")
    assert isinstance(load(skill_ckpt.checkpoint), LoadedWAM)
