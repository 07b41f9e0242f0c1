"""`LearnedWAM`: a learned-WAM checkpoint behind the WAM protocol.

`reset(prompt)` clears the context and embeds the prompt (the stored embedding for a training prompt, MiniLM for
any other); `infer(obs)` appends the observation to a context of the last L and returns H actions. Each chunk is
validated: non-finite output is refused (`HarnessError`); joint targets outside the limits stored in the
checkpoint are clipped to them (the arm's controller would clip them anyway; refusing would end a skill over a
target a hair past a limit) and the count of clipped values is in ``ActionChunk.info["clipped"]``; the gripper
command is clipped to [0, 1]. It reads only the observation: two views, q and u.
"""

from __future__ import annotations

from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from harnesswam._optional import require
from harnesswam.errors import HarnessError, UserError
from harnesswam.progress.text import MiniLMEmbedder, canonical_prompt
from harnesswam.types import ActionChunk, Observation
from harnesswam.wam.learned.checkpoint import LoadedWAM, load
from harnesswam.wam.learned.data import resize_views
from harnesswam.wam.learned.model import N_JOINTS

torch = require("torch", "train")


class LearnedWAM:
    """The WAM protocol over a trained network; its memory is the last ``context`` observations."""

    def __init__(self, loaded: LoadedWAM) -> None:
        self._loaded = loaded
        self._net = loaded.net.eval()
        cfg = self._net.config
        self._lo = np.array([lo for lo, _ in cfg.joint_limits])
        self._hi = np.array([hi for _, hi in cfg.joint_limits])
        self._context: deque[tuple[torch.Tensor, torch.Tensor]] = deque(maxlen=cfg.context)
        self._prompt: torch.Tensor | None = None
        self._embedder: MiniLMEmbedder | None = None

    @classmethod
    def load(cls, ckpt: str | Path) -> LearnedWAM:
        """A policy from a checkpoint written by `harnesswam train-wam` (one-line UserError for a bad file)."""
        return cls(load(Path(ckpt)))

    @property
    def checkpoint(self) -> LoadedWAM:
        return self._loaded

    @property
    def metadata(self) -> dict[str, Any]:
        cfg = self._net.config
        return {
            "name": "learned",
            "action_horizon": cfg.horizon,
            "action_dim": N_JOINTS + 1,
            "camera_keys": ["agent", "wrist"],
            "context": cfg.context,
            "conditioning": self._loaded.conditioning.value,
        }

    @property
    def context_length(self) -> int:
        """Observations currently held (0 after `reset`, at most L)."""
        return len(self._context)

    def reset(self, prompt: str) -> None:
        text = canonical_prompt(prompt)
        if text in self._loaded.vocab:
            self._prompt = self._loaded.text_table[self._loaded.vocab.index(text)]
        else:
            if self._embedder is None:
                self._embedder = MiniLMEmbedder()
            self._prompt = torch.from_numpy(self._embedder.embed([text])[0])
        self._context.clear()

    def infer(self, obs: Observation) -> ActionChunk:
        if self._prompt is None:
            raise HarnessError("LearnedWAM.infer before reset(prompt)")
        q = np.asarray(obs.q, dtype=np.float64)
        if q.shape != (N_JOINTS,):
            raise UserError(f"observation q must have shape ({N_JOINTS},), got {q.shape}")
        agent, wrist = obs.views()
        s = self._net.config.image_size
        views = torch.stack([resize_views(np.asarray(agent)[None], s)[0], resize_views(np.asarray(wrist)[None], s)[0]])
        state = torch.tensor([*q, float(obs.u)], dtype=torch.float32)
        self._context.append((views, state))
        items = [self._context[0]] * (self._context.maxlen - len(self._context)) + list(self._context)
        frames = torch.stack([v for v, _ in items])[None]
        states = torch.stack([x for _, x in items])[None]
        with torch.no_grad():
            pred = self._net(frames, states, self._prompt[None])
            actions = self._net.to_actions(pred, torch.from_numpy(q).float()[None])[0].double().numpy()
        if not np.isfinite(actions).all():
            raise HarnessError("LearnedWAM produced a non-finite action chunk")
        joints = actions[:, :N_JOINTS]
        clipped = int(((joints < self._lo) | (joints > self._hi)).sum())
        actions[:, :N_JOINTS] = np.clip(joints, self._lo, self._hi)
        actions[:, N_JOINTS] = np.clip(actions[:, N_JOINTS], 0.0, 1.0)
        return ActionChunk(actions=actions, info={"clipped": clipped})
