"""Feature statistics as LeRobot (``lerobot.datasets.compute_stats``) computes them: per episode, then aggregated.

Per episode and feature: ``min``, ``max``, ``mean``, ``std``, ``count`` and the quantiles ``q01 q10 q50 q90 q99``
that LeRobot's quantile normalizers need. Quantiles come from a 5000-bin histogram spanning [min, max] (padded by
1e-10): the first bin whose cumulative count reaches ``q * count``, linearly interpolated inside that bin. Vectors
and scalars are reduced over frames in their own dtype (float32 state/action, float64 timestamps, int64 indices)
as LeRobot does. Images are reduced per channel over the pixels of a sample of frames (all frames up to 99, then
``len ** 0.75`` of them, at least 100, spread evenly; frames of 300 pixels or more are strided down to ~150), in
[0, 1], shaped (3, 1, 1), with ``count`` the number of sampled frames. One deliberate difference: LeRobot squares
uint8 pixels without widening (they wrap past 255, so its image ``std`` is mostly 0); ours is the true std.

The dataset's ``meta/stats.json`` aggregates the episodes one at a time, as LeRobot's writer does: min of mins,
max of maxes, count-weighted mean, the pooled variance, and count-weighted means of each quantile.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
QUANTILE_KEYS = tuple(f"q{int(q * 100):02d}" for q in QUANTILES)
BINS = 5000

Stats = dict[str, np.ndarray]


def sample_indices(length: int) -> list[int]:
    """The frames of an episode of ``length`` frames whose images enter its statistics (LeRobot's sample)."""
    low = min(100, length)
    num = max(low, min(int(length**0.75), 10_000))
    return np.round(np.linspace(0, length - 1, num)).astype(int).tolist()


def downsample(image: np.ndarray) -> np.ndarray:
    """An (H, W, C) image strided as LeRobot strides sampled frames: unchanged below 300 pixels on each side."""
    h, w = image.shape[:2]
    if max(h, w) < 300:
        return image
    factor = int(w / 150) if w > h else int(h / 150)
    return image[::factor, ::factor]


def channel_counts(image: np.ndarray) -> np.ndarray:
    """(C, 256) counts of each uint8 value per channel of an (H, W, C) image, after ``downsample``."""
    small = downsample(image).reshape(-1, image.shape[-1])
    return np.stack([np.bincount(small[:, c], minlength=256) for c in range(small.shape[1])])


def _quantile(hist: np.ndarray, edges: np.ndarray, target: float) -> float:
    cumsum = np.cumsum(hist)
    idx = int(np.searchsorted(cumsum, target))
    if idx == 0:
        return edges[0]
    if idx >= len(cumsum):
        return edges[-1]
    before = cumsum[idx - 1]
    inside = cumsum[idx] - before
    if inside == 0:
        return edges[idx]
    return edges[idx] + (target - before) / inside * (edges[idx + 1] - edges[idx])


def _quantiles(hists: Sequence[np.ndarray], edges: Sequence[np.ndarray], rows: int) -> Stats:
    return {
        key: np.array([_quantile(h, e, q * rows) for h, e in zip(hists, edges, strict=True)])
        for key, q in zip(QUANTILE_KEYS, QUANTILES, strict=True)
    }


def vector_stats(values: np.ndarray) -> Stats:
    """Statistics of one episode's (T,) scalars or (T, D) vectors; shapes (1,) or (D,)."""
    values = np.asarray(values)
    if values.ndim not in (1, 2) or values.shape[0] == 0:
        raise ValueError(f"expected (T,) or (T, D) values with T >= 1, got shape {values.shape}")
    batch = values.reshape(-1, 1) if values.ndim == 1 else values
    rows = batch.shape[0]
    if rows < 2:
        mean = np.mean(batch, axis=0)
        out = {"min": np.min(batch, axis=0), "max": np.max(batch, axis=0), "mean": mean, "std": np.std(batch, axis=0)}
        out |= {key: mean.copy() for key in QUANTILE_KEYS}
    else:
        low, high = np.min(batch, axis=0), np.max(batch, axis=0)
        mean, squares = np.mean(batch, axis=0), np.mean(batch**2, axis=0)
        edges = [np.linspace(low[i] - 1e-10, high[i] + 1e-10, BINS + 1) for i in range(batch.shape[1])]
        hists = [np.histogram(batch[:, i], bins=edges[i])[0].astype(np.float64) for i in range(batch.shape[1])]
        std = np.sqrt(np.maximum(0, squares - mean**2))
        out = {"min": low, "max": high, "mean": mean, "std": std} | _quantiles(hists, edges, rows)
    out["count"] = np.array([rows])
    return out


def image_stats(counts: np.ndarray, frames: int) -> Stats:
    """Statistics of one episode's sampled images from their summed ``channel_counts`` (C, 256); values in
    [0, 1] shaped (C, 1, 1), ``count`` the number of sampled ``frames``."""
    counts = np.asarray(counts, dtype=np.int64)
    if counts.ndim != 2 or counts.shape[1] != 256 or frames < 1:
        raise ValueError(f"expected (C, 256) value counts of at least one frame, got {counts.shape}, {frames}")
    rows = int(counts[0].sum())
    values = np.arange(256, dtype=np.float64)
    mean = counts @ values / rows
    std = np.sqrt(np.maximum(0.0, counts @ (values * values) / rows - mean * mean))
    present = [np.flatnonzero(c) for c in counts]
    low = np.array([p[0] for p in present], dtype=np.uint8)
    high = np.array([p[-1] for p in present], dtype=np.uint8)
    if rows < 2:
        out = {"min": low, "max": high, "mean": mean, "std": std} | {k: mean.copy() for k in QUANTILE_KEYS}
    else:
        levels = np.arange(256, dtype=np.uint8)
        edges = [np.linspace(low[c] - 1e-10, high[c] + 1e-10, BINS + 1) for c in range(len(counts))]
        hists = [np.histogram(levels, bins=edges[c], weights=counts[c])[0] for c in range(len(counts))]
        out = {"min": low, "max": high, "mean": mean, "std": std} | _quantiles(hists, edges, rows)
    out = {k: (np.asarray(v) / 255.0).reshape(-1, 1, 1) for k, v in out.items()}
    return out | {"count": np.array([frames])}


def aggregate(stats: Sequence[Stats]) -> Stats:
    """One feature's statistics over several episodes (or datasets), LeRobot's ``aggregate_feature_stats``."""
    if not stats:
        raise ValueError("aggregate needs at least one set of statistics")
    means = np.stack([s["mean"] for s in stats])
    variances = np.stack([s["std"] ** 2 for s in stats])
    counts = np.stack([s["count"] for s in stats])
    total = counts.sum(axis=0)
    while counts.ndim < means.ndim:
        counts = np.expand_dims(counts, axis=-1)
    mean = (means * counts).sum(axis=0) / total
    variance = ((variances + (means - mean) ** 2) * counts).sum(axis=0) / total
    out = {
        "min": np.min(np.stack([s["min"] for s in stats]), axis=0),
        "max": np.max(np.stack([s["max"] for s in stats]), axis=0),
        "mean": mean,
        "std": np.sqrt(variance),
        "count": total,
    }
    for key in QUANTILE_KEYS:
        if all(key in s for s in stats):
            out[key] = (np.stack([s[key] for s in stats]) * counts).sum(axis=0) / total
    return out


def running_aggregate(episodes: Sequence[Stats]) -> Stats:
    """The aggregate LeRobot's writer keeps: each episode folded into the statistics of those before it."""
    total = episodes[0]
    for ep in episodes[1:]:
        total = aggregate([total, ep])
    return total


def to_json(stats: Mapping[str, np.ndarray]) -> dict[str, list]:
    """Nested lists of plain numbers, in LeRobot's key order (min, max, mean, std, count, quantiles)."""
    order = ("min", "max", "mean", "std", "count", *QUANTILE_KEYS)
    return {k: np.asarray(stats[k]).tolist() for k in order if k in stats}
