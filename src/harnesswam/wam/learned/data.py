"""Behaviour-cloning samples for the learned WAM from a LeRobot v3 dataset.

Two conditionings (`Conditioning`):

- ``skill``: one sample per frame of every *successful* subtask segment, under its canonical prompt; the context
  and the chunk stay inside the segment (frames past its end are masked out of the loss). Failed segments are left
  out: cloning them would teach the failures the executor injected.
- ``task``: one sample per frame of every whole episode, under the episode's instruction; frames inside failed
  segments are neither samples nor chunk targets (masked), so the policy learns the recoveries, not the failures.

A sample at frame t sees frames ``t-L+1..t`` (the first frame of its segment or episode repeated before its start)
and targets the actions ``t..t+H-1`` (the action at frame t is the one sent from t's observation).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harnesswam._optional import require
from harnesswam.errors import UserError
from harnesswam.progress.checkpoint import atomic_save
from harnesswam.progress.data import SkillSegment
from harnesswam.progress.text import canonical_prompt
from harnesswam.wam.learned.conditioning import Conditioning

torch = require("torch", "train")
tqdm = require("tqdm", "train").tqdm


@dataclass(frozen=True)
class Frames:
    """Every frame of the used episodes: views resized to the model's input, proprioception and actions."""

    views: torch.Tensor  # (N, 2, s, s, 3) uint8: agent, wrist
    states: torch.Tensor  # (N, 8) float32: q then u
    actions: torch.Tensor  # (N, 8) float32: joint targets then gripper command
    offsets: dict[int, int]  # episode position -> global index of its frame 0
    image_size: int  # the dataset's own camera resolution (the simulator renders at it in eval-wam)


def resize_views(views: np.ndarray, size: int) -> torch.Tensor:
    """uint8 frames (N, H, W, 3) -> uint8 (N, size, size, 3) (area-resized; unchanged at that size)."""
    from harnesswam.progress.encoders import to_tensor

    x = torch.from_numpy(np.ascontiguousarray(views))
    if x.shape[1] == size and x.shape[2] == size:
        return x
    return (to_tensor(x, size) * 255.0).round().clamp(0, 255).to(torch.uint8).permute(0, 2, 3, 1).contiguous()


def load_frames(ds: object, episodes: Sequence[int], size: int, cache: Path | None, key: str) -> Frames:
    """Decode the episodes (or reuse ``cache``/wam-<key>-<size>.pt written by an earlier run)."""
    path = None if cache is None else Path(cache) / f"wam-{key}-{size}.pt"
    if path is not None and path.is_file():
        try:
            data = torch.load(path, weights_only=True)
            frames = Frames(
                data["views"],
                data["states"],
                data["actions"],
                {int(k): int(v) for k, v in data["offsets"].items()},
                int(data["image_size"]),
            )
        except Exception:  # torch's message proposes unsafe loading: never pass it on
            raise UserError(f"{path}: not a readable frame cache; delete it to re-read the dataset") from None
        if not set(episodes) <= set(frames.offsets):
            raise UserError(f"{path} does not hold every episode needed; delete it to re-read the dataset")
        return frames
    views, states, actions, offsets, cursor, native = [], [], [], {}, 0, size
    for pos in tqdm(
        sorted(set(episodes)), desc="read episodes", unit="ep", disable=cache is None and len(episodes) < 4
    ):
        ep = ds.load_episode(pos)
        native = int(ep.agent.shape[1])
        offsets[pos] = cursor
        views.append(torch.stack([resize_views(ep.agent, size), resize_views(ep.wrist, size)], dim=1))
        states.append(torch.from_numpy(np.asarray(ep.state, np.float32)))
        actions.append(torch.from_numpy(np.asarray(ep.action, np.float32)))
        cursor += len(ep)
    if not views:
        raise UserError("no frames to load: the selected episodes are empty")
    frames = Frames(torch.cat(views), torch.cat(states), torch.cat(actions), offsets, native)
    if frames.states.shape[1] != 8 or frames.actions.shape[1] != 8:
        raise UserError(
            f"expected observation.state and action of width 8, got {frames.states.shape[1]} and "
            f"{frames.actions.shape[1]}"
        )
    if path is not None:
        doc = {
            "views": frames.views,
            "states": frames.states,
            "actions": frames.actions,
            "offsets": {str(k): v for k, v in offsets.items()},
            "image_size": native,
        }
        atomic_save(doc, path, force=True)
    return frames


@dataclass(frozen=True)
class Batch:
    """B samples: context views (B, L, 2, s, s, 3), states (B, L, 8), prompt ids (B,), current q (B, 7), target
    actions (B, H, 8) and the loss mask (B, H)."""

    views: torch.Tensor
    states: torch.Tensor
    prompts: torch.Tensor
    q: torch.Tensor
    targets: torch.Tensor
    mask: torch.Tensor


class SampleTable:
    """The samples of one split: for each, its frame t, the first frame its context may see, the last frame its
    chunk may target, and its prompt id; plus a per-frame validity flag (False inside failed segments)."""

    def __init__(
        self,
        ds: object,
        segments: Sequence[SkillSegment],
        episodes: Sequence[int],
        frames: Frames,
        conditioning: Conditioning,
        vocab: Sequence[str],
    ) -> None:
        index = {p: i for i, p in enumerate(vocab)}
        keep = set(episodes)
        valid = torch.ones(frames.states.shape[0], dtype=torch.bool)
        rows: list[np.ndarray] = []
        for seg in segments:
            if seg.episode not in keep:
                continue
            a, b = frames.offsets[seg.episode] + seg.start, frames.offsets[seg.episode] + seg.end
            if conditioning is Conditioning.SKILL and seg.success:
                rows.append(self._rows(a, a, b, index[seg.prompt]))
            elif conditioning is Conditioning.TASK and not seg.success:
                valid[a : b + 1] = False
        if conditioning is Conditioning.TASK:
            for pos in sorted(keep):
                meta = ds.episodes[pos]
                a = frames.offsets[pos]
                rows.append(self._rows(a, a, a + int(meta.length) - 1, index[canonical_prompt(meta.task)]))
        table = np.concatenate(rows) if rows else np.zeros((0, 4), np.int64)
        if conditioning is Conditioning.TASK:
            table = table[valid.numpy()[table[:, 0]]]
        if not len(table):
            raise UserError(f"no {conditioning.value} samples in this split (no successful segments?)")
        self.table = torch.from_numpy(table)
        self.valid = valid
        self.frames = frames

    @staticmethod
    def _rows(lo: int, first: int, last: int, prompt: int) -> np.ndarray:
        t = np.arange(first, last + 1)
        return np.stack([t, np.full_like(t, lo), np.full_like(t, last), np.full_like(t, prompt)], axis=1)

    def __len__(self) -> int:
        return int(self.table.shape[0])

    def batch(self, rows: torch.Tensor, context: int, horizon: int) -> Batch:
        """The samples at positions ``rows`` of the table."""
        t, lo, hi, prompt = self.table[rows].unbind(1)
        ctx = torch.maximum(t[:, None] + torch.arange(-context + 1, 1), lo[:, None])
        ahead = t[:, None] + torch.arange(horizon)
        tgt = torch.minimum(ahead, hi[:, None])
        mask = (ahead <= hi[:, None]) & self.valid[tgt]
        f = self.frames
        return Batch(f.views[ctx], f.states[ctx], prompt, f.states[t, :7], f.actions[tgt], mask)

    def joint_deltas(self, horizon: int, limit: int = 20_000) -> torch.Tensor:
        """``q_target - q_t`` of the unmasked chunk entries of up to ``limit`` evenly strided samples, (M, 7): what
        the network's joint-delta scale is measured on (over the whole chunk, so far entries are O(1) too)."""
        rows = torch.linspace(0, len(self) - 1, min(len(self), limit)).round().long()
        t, _, hi, _ = self.table[rows].unbind(1)
        ahead = t[:, None] + torch.arange(horizon)
        tgt = torch.minimum(ahead, hi[:, None])
        mask = (ahead <= hi[:, None]) & self.valid[tgt]
        return (self.frames.actions[tgt, :7] - self.frames.states[t, None, :7])[mask]

    def sample(self, rng: np.random.Generator, size: int, context: int, horizon: int) -> Batch:
        return self.batch(torch.from_numpy(rng.integers(0, len(self), size=size)), context, horizon)


def prompts_of(ds: object, segments: Sequence[SkillSegment], conditioning: Conditioning) -> list[str]:
    """The prompts a policy of this conditioning is trained on: segment prompts or episode instructions."""
    if conditioning is Conditioning.SKILL:
        return [s.prompt for s in segments if s.success]
    return [canonical_prompt(ep.task) for ep in ds.episodes]
