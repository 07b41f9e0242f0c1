"""Training data for F_phi from skill segments of a LeRobot v3 dataset: labels, windows, episode splits, frame
stores and the grouped batch sampler used by the temporal loss terms."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harnesswam._optional import require
from harnesswam.errors import UserError
from harnesswam.progress.losses import ProgressTargets, progress_to_bins
from harnesswam.progress.text import canonical_prompt

torch = require("torch", "train")

SUCCESS = "success"


@dataclass(frozen=True)
class LabelConfig:
    """How progress and completion labels are derived from a skill segment."""

    completion_tail: int = 4  # the last completion_tail frames of a successful segment are labelled completed
    failed_cap: float = 0.5  # progress targets inside a failed segment are normalised time capped at this value


@dataclass(frozen=True)
class SkillSegment:
    """One annotated skill execution: frames ``start..end`` (inclusive) of an episode under one prompt."""

    episode: int  # position of the episode in the dataset
    prompt: str  # canonical skill prompt
    start: int  # first frame (episode-local)
    end: int  # last frame, inclusive
    outcome: str  # "success" or the failure kind

    @property
    def success(self) -> bool:
        return self.outcome == SUCCESS

    @property
    def length(self) -> int:
        return self.end - self.start + 1


def segment_labels(seg: SkillSegment, config: LabelConfig) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame (progress, completion) targets of a segment, each ``(length,)`` float32."""
    n = seg.length
    tau = np.ones(1, np.float32) if n == 1 else np.arange(n, dtype=np.float32) / np.float32(n - 1)
    completion = np.zeros(n, np.float32)
    if seg.success:
        completion[max(0, n - config.completion_tail) :] = 1.0
        return tau, completion
    return np.minimum(tau, np.float32(config.failed_cap)), completion


def window_indices(start: int, t: int, window: int) -> np.ndarray:
    """Frame indices of the L-window ending at t, padded at the segment start by repeating its first frame."""
    return np.maximum(np.arange(t - window + 1, t + 1), start)


def split_episodes(n_episodes: int, val_fraction: float, test_fraction: float, seed: int) -> dict[str, list[int]]:
    """Seeded split of episode positions into train / val / test (val and test get at least one each if asked)."""
    if n_episodes < 3 and (val_fraction > 0 or test_fraction > 0):
        raise UserError(f"need at least 3 episodes to split into train/val/test, the dataset has {n_episodes}")
    order = np.random.default_rng(seed).permutation(n_episodes).tolist()
    n_val = max(1, round(val_fraction * n_episodes)) if val_fraction > 0 else 0
    n_test = max(1, round(test_fraction * n_episodes)) if test_fraction > 0 else 0
    return {
        "val": sorted(order[:n_val]),
        "test": sorted(order[n_val : n_val + n_test]),
        "train": sorted(order[n_val + n_test :]),
    }


def read_segments(root: Path) -> tuple[object, list[SkillSegment]]:
    """Open a LeRobot v3 dataset and list its skill segments (needs subtask annotations)."""
    from harnesswam.data.lerobot import LeRobotDataset

    ds = LeRobotDataset(root)
    segments: list[SkillSegment] = []
    for pos, ep in enumerate(ds.episodes):
        for seg in ep.segments:
            if not 0 <= seg.start <= seg.end < ep.length:
                raise UserError(
                    f"{root}: episode {ep.index} has a segment {seg.prompt!r} with frames "
                    f"{seg.start}..{seg.end} outside 0..{ep.length - 1}"
                )
            segments.append(
                SkillSegment(pos, canonical_prompt(seg.prompt), int(seg.start), int(seg.end), str(seg.outcome))
            )
    if not segments:
        raise UserError(
            f"{root}: no skill segments (subtask_names / subtask_start_frames / subtask_end_frames) "
            "in meta/episodes; the progress estimator trains on subtask annotations"
        )
    return ds, segments


@dataclass(frozen=True)
class FrameStore:
    """Per-frame model inputs for every frame of the used episodes: features (frozen encoder) or small images."""

    inputs: torch.Tensor  # (N, V, D) float16 features, or (N, V, s, s, 3) uint8 frames for a trainable encoder
    offsets: dict[int, int]  # episode position -> global index of its frame 0

    def index(self, episode: int, frames: np.ndarray) -> np.ndarray:
        return frames + self.offsets[episode]


def build_frame_store(
    ds: object,
    episodes: Sequence[int],
    encode: Callable[[torch.Tensor], torch.Tensor],
    batch: int = 64,
    progress: Callable[[int], None] | None = None,
) -> FrameStore:
    """Load each episode's two views and turn every frame into model input with ``encode`` (``(n, V, H, W, 3)``
    uint8 -> stored tensor), in chunks of ``batch`` frames, written into one preallocated tensor (peak memory:
    the store plus one decoded episode)."""
    total = sum(int(ds.episodes[pos].length) for pos in set(episodes))
    inputs: torch.Tensor | None = None
    offsets: dict[int, int] = {}
    cursor = 0
    for pos, agent, wrist in ds.iter_views(episodes):
        offsets[pos] = cursor
        for i in range(0, agent.shape[0], batch):
            x = encode(torch.from_numpy(np.stack([agent[i : i + batch], wrist[i : i + batch]], axis=1)))
            if inputs is None:
                inputs = torch.empty((total, *x.shape[1:]), dtype=x.dtype)
            inputs[cursor : cursor + x.shape[0]] = x
            cursor += x.shape[0]
        if progress is not None:
            progress(1)
    if inputs is None:
        raise UserError("no frames to load: the selected episodes are empty")
    if cursor != total:
        raise UserError(f"decoded {cursor} frames of the {total} the episodes table lists")
    return FrameStore(inputs=inputs, offsets=offsets)


@dataclass(frozen=True)
class WindowBatch:
    """G x S windows: global frame indices ``(G*S, L)``, prompt ids ``(G*S,)`` and their targets."""

    frames: torch.Tensor
    prompts: torch.Tensor
    targets: ProgressTargets


class SegmentTable:
    """Labels and windows of a list of segments, with per-frame arrays ready for sampling and evaluation."""

    def __init__(
        self,
        segments: Sequence[SkillSegment],
        store: FrameStore,
        vocab: Sequence[str],
        labels: LabelConfig,
        window: int,
        n_bins: int,
    ) -> None:
        if not segments:
            raise UserError("no skill segments in this split")
        index = {p: i for i, p in enumerate(vocab)}
        unknown = sorted({s.prompt for s in segments} - set(index))
        if unknown:
            raise UserError(f"prompts not in the model vocabulary: {unknown}")
        self.segments = tuple(segments)
        self.window, self.n_bins = window, n_bins
        self.prompt_ids = np.array([index[s.prompt] for s in segments], np.int64)
        self.progress: list[np.ndarray] = []
        self.completion: list[np.ndarray] = []
        self.windows: list[np.ndarray] = []  # per segment: (length, L) global frame indices
        for seg in segments:
            y, c = segment_labels(seg, labels)
            self.progress.append(y)
            self.completion.append(c)
            local = np.stack([window_indices(seg.start, t, window) for t in range(seg.start, seg.end + 1)])
            self.windows.append(store.index(seg.episode, local))
        self.n_frames = int(sum(s.length for s in segments))
        self.failed_ids = np.array([i for i, s in enumerate(segments) if not s.success], np.int64)
        self.success_ids = np.array([i for i, s in enumerate(segments) if s.success], np.int64)

    def sample(
        self,
        rng: np.random.Generator,
        groups: int,
        group_size: int,
        endpoint_prob: float,
        failed_fraction: float | None = None,
    ) -> WindowBatch:
        """G groups of S consecutive windows; each group starts at a segment start or ends at its end with
        probability ``endpoint_prob`` / 2 each, else anywhere.

        ``failed_fraction`` None draws segments uniformly; a value f draws round(f * G) groups from failed
        segments and the rest from successful ones (when the table has both kinds)."""
        segs = self._draw_segments(rng, groups, failed_fraction)
        rows = []
        for g in segs:
            n = self.segments[g].length
            u = rng.random()
            hi = max(0, n - group_size)
            a = 0 if u < endpoint_prob / 2 else hi if u < endpoint_prob else int(rng.integers(0, hi + 1))
            rows.append((g, np.minimum(np.arange(a, a + group_size), n - 1)))
        return self._batch(rows)

    def _draw_segments(self, rng: np.random.Generator, groups: int, failed_fraction: float | None) -> np.ndarray:
        if failed_fraction is not None and not 0.0 <= failed_fraction <= 1.0:
            raise UserError(f"failed_fraction must be in [0, 1], got {failed_fraction}")
        if failed_fraction is None or not self.failed_ids.size or not self.success_ids.size:
            return rng.integers(0, len(self.segments), size=groups)
        n_failed = round(failed_fraction * groups)
        segs = np.concatenate(
            [rng.choice(self.failed_ids, size=n_failed), rng.choice(self.success_ids, size=groups - n_failed)]
        )
        return rng.permutation(segs)

    def segment_batch(self, seg: int) -> WindowBatch:
        """Every window of one segment as a single group (for evaluation)."""
        return self._batch([(seg, np.arange(self.segments[seg].length))])

    def _batch(self, rows: list[tuple[int, np.ndarray]]) -> WindowBatch:
        frames = np.concatenate([self.windows[g][t] for g, t in rows])
        prompts = np.concatenate([np.full(len(t), self.prompt_ids[g]) for g, t in rows])
        y = torch.from_numpy(np.stack([self.progress[g][t] for g, t in rows]))
        c = torch.from_numpy(np.stack([self.completion[g][t] for g, t in rows]))
        succ = [self.segments[g].success for g, _ in rows]
        lengths = [self.segments[g].length for g, _ in rows]
        start = torch.from_numpy(np.stack([t == 0 for _, t in rows]))
        end = torch.from_numpy(np.stack([(t == n - 1) & s for (_, t), n, s in zip(rows, lengths, succ, strict=True)]))
        targets = ProgressTargets(
            progress=y,
            completion=c,
            bins=progress_to_bins(y, self.n_bins),
            start=start,
            end=end,
            ordered=torch.tensor(succ),
        )
        return WindowBatch(frames=torch.from_numpy(frames), prompts=torch.from_numpy(prompts), targets=targets)
