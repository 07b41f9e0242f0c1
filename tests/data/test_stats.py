"""LeRobot-style statistics (quantiles included) checked against numpy, and as our writer stores them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from tests.data.test_lerobot import EPISODES, SIZE

from harnesswam.data import stats as S
from harnesswam.data.lerobot import AGENT_KEY, STATE_KEY, LeRobotWriter


def _bin(values: np.ndarray) -> float:
    """Width of one quantile bin over ``values``' range."""
    return float(values.max() - values.min() + 2e-10) / S.BINS


def test_vector_quantiles_lie_within_one_bin_of_numpys_and_the_rest_is_exact() -> None:
    x = np.random.default_rng(3).normal(size=(257, 4)).astype(np.float32)
    got = S.vector_stats(x)
    assert set(got) == {"min", "max", "mean", "std", "count", *S.QUANTILE_KEYS}
    assert got["count"].tolist() == [257] and all(got[k].shape == (4,) for k in got if k != "count")
    np.testing.assert_array_equal(got["min"], x.min(0))
    np.testing.assert_array_equal(got["max"], x.max(0))
    np.testing.assert_allclose(got["mean"], x.mean(0), rtol=1e-5)
    np.testing.assert_allclose(got["std"], x.astype(np.float64).std(0), rtol=1e-4)
    for key, q in zip(S.QUANTILE_KEYS, S.QUANTILES, strict=True):
        want = np.quantile(x, q, axis=0, method="inverted_cdf")
        for d in range(4):
            assert abs(got[key][d] - want[d]) <= _bin(x[:, d]), (key, d)
    scalars = S.vector_stats(np.arange(10))
    assert scalars["q50"].shape == (1,) and scalars["q50"][0] == pytest.approx(4.0, abs=1e-2)
    single = S.vector_stats(np.ones((1, 3), np.float32))
    assert single["q99"].tolist() == [1.0] * 3 and single["std"].tolist() == [0.0] * 3
    with pytest.raises(ValueError, match="expected"):
        S.vector_stats(np.zeros((0, 3)))


def test_image_stats_are_per_channel_in_unit_range_over_the_pixels() -> None:
    imgs = np.random.default_rng(4).integers(0, 256, (5, 20, 24, 3), dtype=np.uint8)
    got = S.image_stats(np.sum([S.channel_counts(i) for i in imgs], axis=0), len(imgs))
    pixels = imgs.reshape(-1, 3).astype(np.float64) / 255.0
    assert got["count"].tolist() == [5] and all(got[k].shape == (3, 1, 1) for k in got if k != "count")
    np.testing.assert_allclose(got["mean"].ravel(), pixels.mean(0), rtol=1e-12)
    np.testing.assert_allclose(got["std"].ravel(), pixels.std(0), rtol=1e-9)
    np.testing.assert_array_equal(got["min"].ravel(), pixels.min(0))
    for key, q in zip(S.QUANTILE_KEYS, S.QUANTILES, strict=True):
        want = np.quantile(pixels, q, axis=0, method="inverted_cdf")
        assert np.all(np.abs(got[key].ravel() - want) <= 1.0 / S.BINS), key


def test_sampling_and_downsampling_follow_lerobot() -> None:
    assert S.sample_indices(40) == list(range(40))
    picked = S.sample_indices(1000)
    assert len(picked) == 177 and picked[0] == 0 and picked[-1] == 999
    assert len(S.sample_indices(300)) == 100
    assert S.downsample(np.zeros((256, 256, 3))).shape == (256, 256, 3)
    assert S.downsample(np.zeros((480, 640, 3))).shape == (120, 160, 3)


def test_aggregation_pools_episodes_weighted_by_count() -> None:
    rng = np.random.default_rng(5)
    a, b = rng.normal(size=(30, 2)), rng.normal(2.0, 3.0, size=(90, 2))
    total = S.running_aggregate([S.vector_stats(a), S.vector_stats(b)])
    both = np.concatenate([a, b])
    np.testing.assert_allclose(total["mean"], both.mean(0), rtol=1e-12)
    np.testing.assert_allclose(total["std"], both.std(0), rtol=1e-9)
    assert total["count"].tolist() == [120]
    np.testing.assert_allclose(total["q50"], (30 * S.vector_stats(a)["q50"] + 90 * S.vector_stats(b)["q50"]) / 120)


def test_the_writer_stores_per_episode_stats_and_their_aggregate(tmp_path: Path) -> None:
    root = tmp_path / "ds"
    with LeRobotWriter(root, image_size=(SIZE, SIZE)) as writer:
        for task, frames, segments in EPISODES:
            writer.add_episode(task, frames, segments)
    stats = json.loads((root / "meta" / "stats.json").read_text())
    eps = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pydict()
    assert set(stats) == {
        AGENT_KEY,
        "observation.images.wrist",
        STATE_KEY,
        "action",
        "timestamp",
        "frame_index",
        "episode_index",
        "index",
        "task_index",
    }
    for key in stats:
        assert list(stats[key]) == ["min", "max", "mean", "std", "count", *S.QUANTILE_KEYS], key
    assert np.shape(stats[AGENT_KEY]["q01"]) == (3, 1, 1) and np.shape(stats[STATE_KEY]["q99"]) == (8,)
    assert np.shape(stats["timestamp"]["q50"]) == (1,)
    per_episode = []
    for i, (_, frames, _) in enumerate(EPISODES):
        want = S.vector_stats(frames.state)
        for k in want:
            np.testing.assert_allclose(eps[f"stats/{STATE_KEY}/{k}"][i], want[k], rtol=1e-6)
        per_episode.append(want)
        assert eps[f"stats/{AGENT_KEY}/count"][i] == [len(frames)]
        np.testing.assert_allclose(
            np.ravel(eps[f"stats/{AGENT_KEY}/mean"][i]), frames.agent.reshape(-1, 3).mean(0) / 255.0, rtol=1e-9
        )
    total = S.running_aggregate(per_episode)
    for k in total:
        np.testing.assert_allclose(stats[STATE_KEY][k], total[k], rtol=1e-6)
    assert stats[AGENT_KEY]["count"] == [sum(len(f) for _, f, _ in EPISODES)]
