"""train-wam's library side: a tiny run writes a checkpoint that loads and infers; resume continues; the records
(split, its seed, the data seeds) are stored; task conditioning masks failed segments."""

import numpy as np
import pytest
import torch
from tests.wam.learned.conftest import EPISODES, FAILED_LENGTH, FIRST_SEED, INSTRUCTION, PROMPTS, SIZE, small_config

from harnesswam.errors import OutputExistsError, UserError
from harnesswam.types import Observation
from harnesswam.wam.learned.checkpoint import load
from harnesswam.wam.learned.data import Conditioning, SampleTable, load_frames
from harnesswam.wam.learned.policy import LearnedWAM
from harnesswam.wam.learned.train import split_by_episode, train_wam


def _obs(step: int = 0, q: float = 0.0) -> Observation:
    rng = np.random.default_rng(step)
    img = rng.integers(0, 255, (SIZE, SIZE, 3), dtype=np.uint8)
    return Observation(agent_rgb=img, wrist_rgb=img, q=np.full(7, q), u=1.0, step=step)


def test_a_tiny_run_writes_a_checkpoint_that_loads_and_infers_a_chunk_in_the_limits(skill_ckpt) -> None:
    loaded = load(skill_ckpt.checkpoint)
    assert loaded.conditioning is Conditioning.SKILL
    assert loaded.vocab == tuple(sorted(PROMPTS))
    assert skill_ckpt.checkpoint.stat().st_size < 20e6
    wam = LearnedWAM(loaded)
    wam.reset(PROMPTS[1])
    chunk = wam.infer(_obs())
    cfg = loaded.net.config
    assert chunk.actions.shape == (cfg.horizon, 8) and np.isfinite(chunk.actions).all()
    lo, hi = np.array(cfg.joint_limits).T
    assert (chunk.actions[:, :7] >= lo).all() and (chunk.actions[:, :7] <= hi).all()
    assert ((chunk.actions[:, 7] >= 0) & (chunk.actions[:, 7] <= 1)).all()
    assert wam.metadata["action_horizon"] == cfg.horizon and wam.metadata["context"] == cfg.context


def test_the_checkpoint_records_the_split_its_seed_and_the_data_seeds(skill_ckpt) -> None:
    loaded = load(skill_ckpt.checkpoint)
    split = loaded.record["split"]
    assert sorted(split["train"] + split["val"]) == list(range(EPISODES)) and split["val"]
    assert split == split_by_episode(EPISODES, 0.34, loaded.record["split_seed"])
    assert loaded.training_seeds == tuple(range(FIRST_SEED, FIRST_SEED + EPISODES))
    assert loaded.image_size == SIZE
    assert loaded.record["train_config"]["conditioning"] == "skill"


def test_resume_continues_the_saved_run_and_refuses_a_changed_config(dataset, tmp_path) -> None:
    out = tmp_path / "wam.pt"
    train_wam(dataset, out, small_config(epochs=1), show_progress=False)
    first = load(out).record["history"]
    with pytest.raises(OutputExistsError):
        train_wam(dataset, out, small_config(epochs=2), show_progress=False)
    with pytest.raises(UserError, match=r"differs from the saved run in \['lr'\]"):
        train_wam(dataset, out, small_config(epochs=2, lr=1e-2), resume=True, show_progress=False)
    train_wam(dataset, out, small_config(epochs=2), resume=True, show_progress=False)
    history = load(out).record["history"]
    assert [h["epoch"] for h in history] == [1, 2]
    assert history[0] == first[0], "the resumed run keeps the first epoch's record and trains only the second"


def test_skill_samples_stay_in_successful_segments_and_task_samples_skip_failed_frames(dataset) -> None:
    from harnesswam.progress.data import read_segments

    ds, segments = read_segments(dataset)
    frames = load_frames(ds, range(len(ds)), SIZE, None, "test")
    failed = next(s for s in segments if not s.success)
    a = frames.offsets[failed.episode] + failed.start
    inside = set(range(a, a + FAILED_LENGTH))
    skill = SampleTable(ds, segments, [failed.episode], frames, Conditioning.SKILL, sorted(PROMPTS))
    assert not inside & set(skill.table[:, 0].tolist())
    task = SampleTable(ds, segments, [failed.episode], frames, Conditioning.TASK, [INSTRUCTION])
    assert not inside & set(task.table[:, 0].tolist())
    assert len(task) == ds.episodes[failed.episode].length - FAILED_LENGTH
    batch = task.batch(torch.arange(len(task)), context=3, horizon=5)
    targets = (task.table[:, :1] + torch.arange(5))[batch.mask]
    assert not inside & set(targets.tolist()), "a chunk never targets a frame of the failed segment"
    last = task.table[:, 2]
    assert not batch.mask[(task.table[:, :1] + torch.arange(5)) > last[:, None]].any(), "masked past the end"


def test_a_task_run_is_conditioned_on_the_instruction(dataset, tmp_path) -> None:
    result = train_wam(dataset, tmp_path / "task.pt", small_config(conditioning=Conditioning.TASK), show_progress=False)
    loaded = load(result.checkpoint)
    assert loaded.conditioning is Conditioning.TASK and loaded.vocab == (INSTRUCTION,)


def test_the_frame_cache_is_reused_and_a_broken_one_is_named(dataset, tmp_path) -> None:
    from harnesswam.progress.data import read_segments

    ds, _ = read_segments(dataset)
    first = load_frames(ds, range(len(ds)), 16, tmp_path, "key")
    (cached,) = tmp_path.glob("wam-key-16.pt")
    again = load_frames(ds, range(len(ds)), 16, tmp_path, "key")
    assert torch.equal(first.views, again.views) and first.offsets == again.offsets
    assert first.views.shape[2:] == (16, 16, 3) and first.image_size == SIZE
    cached.write_bytes(b"torn")
    with pytest.raises(UserError, match="not a readable frame cache; delete it"):
        load_frames(ds, range(len(ds)), 16, tmp_path, "key")
