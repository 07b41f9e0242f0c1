"""Labels, windows, episode splits and grouped batches built from skill segments."""

import numpy as np
import pytest
import torch

from harnesswam.errors import UserError
from harnesswam.progress.data import (
    FrameStore,
    LabelConfig,
    SegmentTable,
    SkillSegment,
    segment_labels,
    split_episodes,
    window_indices,
)


def test_success_labels_are_normalised_time_with_completed_tail():
    y, c = segment_labels(SkillSegment(0, "pick up the red cube", 10, 20, "success"), LabelConfig(completion_tail=3))
    assert y[0] == 0.0 and y[-1] == 1.0 and np.all(np.diff(y) > 0)
    assert y[5] == pytest.approx(0.5)
    assert c.tolist() == [0.0] * 8 + [1.0] * 3


def test_failed_labels_never_reach_completion():
    y, c = segment_labels(SkillSegment(0, "pick up the red cube", 0, 40, "missed_grasp"), LabelConfig(failed_cap=0.5))
    assert c.sum() == 0.0
    assert y.max() == pytest.approx(0.5) and y[10] == pytest.approx(0.25)


def test_window_pads_by_repeating_the_segment_start():
    assert window_indices(10, 10, 5).tolist() == [10, 10, 10, 10, 10]
    assert window_indices(10, 12, 5).tolist() == [10, 10, 10, 11, 12]
    assert window_indices(10, 30, 5).tolist() == [26, 27, 28, 29, 30]


def test_split_is_by_episode_seeded_and_disjoint():
    a = split_episodes(20, 0.15, 0.15, seed=3)
    assert a == split_episodes(20, 0.15, 0.15, seed=3)
    assert a != split_episodes(20, 0.15, 0.15, seed=4)
    assert sorted(a["train"] + a["val"] + a["test"]) == list(range(20))
    assert len(a["val"]) == 3 and len(a["test"]) == 3
    with pytest.raises(UserError, match="at least 3 episodes"):
        split_episodes(2, 0.2, 0.2, 0)


def _table(segments, labels=LabelConfig(completion_tail=2)):
    store = FrameStore(inputs=torch.zeros(200, 2, 4), offsets={0: 0, 1: 100})
    vocab = sorted({s.prompt for s in segments})
    return SegmentTable(segments, store, vocab, labels, window=5, n_bins=10)


def test_table_windows_use_global_frame_indices():
    table = _table([SkillSegment(1, "open the top drawer", 3, 12, "success")])
    assert table.windows[0][0].tolist() == [103] * 5
    assert table.windows[0][-1].tolist() == [108, 109, 110, 111, 112]
    assert table.n_frames == 10


def test_sampled_groups_are_consecutive_windows_with_flags():
    segs = [
        SkillSegment(0, "pick up the red cube", 0, 29, "success"),
        SkillSegment(1, "press the button", 0, 19, "stall"),
    ]
    table = _table(segs)
    batch = table.sample(np.random.default_rng(0), groups=64, group_size=8, endpoint_prob=0.5)
    t = batch.targets
    assert batch.frames.shape == (64 * 8, 5) and t.progress.shape == (64, 8)
    last = batch.frames.reshape(64, 8, 5)[:, :, -1]
    assert torch.all(last[:, 1:] - last[:, :-1] == 1)  # consecutive windows
    assert bool(t.start.any()) and bool(t.end.any())
    for g in range(64):
        is_success = int(batch.prompts[g * 8]) == table.prompt_ids[0]
        assert bool(t.ordered[g]) == is_success
        if not is_success:
            assert float(t.completion[g].max()) == 0.0 and not bool(t.end[g].any())
            assert float(t.progress[g].max()) <= 0.5
    assert t.bins.max() <= 9


def _mixed_table():
    segs = [SkillSegment(0, "pick up the red cube", 0, 29, "success") for _ in range(9)]
    return _table([*segs, SkillSegment(1, "press the button", 0, 19, "stall")])


@pytest.mark.parametrize("fraction", [0.0, 0.25, 0.5, 1.0])
def test_sampler_draws_the_requested_share_of_failed_groups(fraction):
    table = _mixed_table()
    for seed in range(5):
        batch = table.sample(np.random.default_rng(seed), 16, 8, 0.25, failed_fraction=fraction)
        n_failed = int((~batch.targets.ordered).sum())
        assert n_failed == round(fraction * 16)


def test_uniform_sampler_keeps_the_natural_share_of_failed_groups():
    table = _mixed_table()  # 1 failed segment of 10
    batch = table.sample(np.random.default_rng(0), 4000, 1, 0.0)
    share = float((~batch.targets.ordered).float().mean())
    assert 0.08 < share < 0.12


def test_failed_fraction_outside_unit_interval_is_a_user_error():
    with pytest.raises(UserError, match="failed_fraction"):
        _mixed_table().sample(np.random.default_rng(0), 16, 8, 0.25, failed_fraction=1.5)


def test_failed_fraction_is_ignored_without_failed_segments():
    table = _table([SkillSegment(0, "pick up the red cube", 0, 29, "success")])
    batch = table.sample(np.random.default_rng(0), 16, 8, 0.25, failed_fraction=0.5)
    assert bool(batch.targets.ordered.all())


def test_short_segment_groups_clip_at_the_end():
    table = _table([SkillSegment(0, "go to the home pose", 0, 2, "success")])
    batch = table.sample(np.random.default_rng(1), groups=2, group_size=8, endpoint_prob=0.0)
    assert batch.targets.progress[0].tolist() == [0.0, 0.5] + [1.0] * 6


def test_unknown_prompt_in_table_is_a_user_error():
    store = FrameStore(inputs=torch.zeros(10, 2, 4), offsets={0: 0})
    with pytest.raises(UserError, match="vocabulary"):
        SegmentTable([SkillSegment(0, "fly away", 0, 3, "success")], store, ["press the button"], LabelConfig(), 5, 10)
