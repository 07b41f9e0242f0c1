"""The held-out metrics behind docs/progress.md, on hand-built per-frame predictions."""

import numpy as np
import pytest

from harnesswam.progress.data import SkillSegment
from harnesswam.progress.evaluate import SegmentPrediction, auroc, progress_metrics


def _pred(outcome: str, length: int, progress: np.ndarray, completion: np.ndarray, start: int = 0) -> SegmentPrediction:
    seg = SkillSegment(0, "pick up the red cube", start, start + length - 1, outcome)
    tau = np.arange(length, dtype=np.float32) / (length - 1)
    target = tau if outcome == "success" else np.minimum(tau, 0.5)
    done = np.zeros(length, np.float32)
    if outcome == "success":
        done[-4:] = 1.0
    return SegmentPrediction(seg, progress.astype(np.float32), completion.astype(np.float32), target, done)


def _ramp(length: int, c_from: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Perfect progress; completion probability 0.99 from frame c_from on (never if None)."""
    p = np.arange(length, dtype=np.float32) / (length - 1)
    c = np.zeros(length, np.float32)
    if c_from is not None:
        c[c_from:] = 0.99
    return p, c


def test_a_completion_event_at_the_segment_end_is_a_hit_and_an_early_one_is_not():
    on_time = _pred("success", 40, *_ramp(40, 35))  # fires at frame 37 (3 steps above): end is 39, within 10
    never = _pred("success", 40, *_ramp(40, None))
    p, c = _ramp(60, None)
    p[10:] = 0.9  # progress jumps early and stays: an event at frame 12, 47 frames before the end
    c[10:13] = 0.99
    early = _pred("success", 60, p, c)
    m = progress_metrics([on_time, never, early])
    assert (m.n_success, m.n_failed) == (3, 0)
    assert m.event_recall == pytest.approx(1 / 3)
    assert m.event_precision == pytest.approx(1 / 2)
    assert np.isnan(m.false_completion_rate) and m.false_by_outcome == {}


def test_tolerance_decides_whether_an_event_counts():
    p, c = _ramp(60, 40)
    p[40:] = 0.9  # progress and completion both high from frame 40: an event at frame 42, 17 frames early
    pred = _pred("success", 60, p, c)
    assert progress_metrics([pred], tolerance=10).event_recall == 0.0
    assert progress_metrics([pred], tolerance=20).event_recall == 1.0


def test_false_completions_are_counted_per_failed_segment_and_per_failure_kind():
    fooled_p, fooled_c = np.full(30, 0.95, np.float32), np.full(30, 0.99, np.float32)
    fooled_twice_c = fooled_c.copy()
    fooled_twice_c[10:15] = 0.0  # drops below the re-arm threshold, then fires again: still one segment
    honest_p, honest_c = np.full(30, 0.4, np.float32), np.zeros(30, np.float32)
    preds = [
        _pred("missed_grasp", 30, fooled_p, fooled_c),
        _pred("missed_grasp", 30, fooled_p, fooled_twice_c),
        _pred("missed_grasp", 30, honest_p, honest_c),
        _pred("drop", 30, honest_p, honest_c),
    ]
    m = progress_metrics(preds)
    assert (m.n_success, m.n_failed) == (0, 4)
    assert m.false_completion_rate == pytest.approx(2 / 4)
    assert m.false_by_outcome == {"drop": [0, 1], "missed_grasp": [2, 3]}
    assert np.isnan(m.event_recall) and m.event_precision == 0.0  # every event fired was a false one


def test_mae_is_over_successful_frames_and_failed_frames_separately():
    p, c = _ramp(11, 8)
    succ = _pred("success", 11, p + 0.1, c)
    fail = _pred("stall", 11, np.full(11, 0.5, np.float32), np.zeros(11, np.float32))
    m = progress_metrics([succ, fail])
    assert m.mae == pytest.approx(0.1, abs=1e-6)
    expected_failed = np.mean(np.abs(0.5 - np.minimum(np.arange(11) / 10, 0.5)))
    assert m.mae_failed == pytest.approx(expected_failed, abs=1e-6)
    assert m.n_frames == 22


def test_auroc_on_known_scores():
    labels = np.array([0, 0, 1, 1])
    assert auroc(np.array([0.1, 0.2, 0.8, 0.9]), labels) == 1.0
    assert auroc(np.array([0.9, 0.8, 0.2, 0.1]), labels) == 0.0
    assert auroc(np.array([0.5, 0.5, 0.5, 0.5]), labels) == 0.5  # ties count half
    assert auroc(np.array([0.1, 0.4, 0.35, 0.8]), labels) == 0.75
    assert np.isnan(auroc(np.array([0.1, 0.2]), np.array([1, 1])))
