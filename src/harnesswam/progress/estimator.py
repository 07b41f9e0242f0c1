"""Inference with F_phi on CPU: batched ``estimate`` and the streaming ``reset``/``push`` used by the fast loop.

The streaming form keeps a rolling cache of per-frame features, so each new step encodes only the newest pair of
views; the first estimates of a skill repeat its first frame, exactly as in training. It runs TorchScript traces of
the network (traced on the first step of each input shape, then frozen): the same operators as the eager module
without Python's per-layer overhead, which on a step's single frame pair is most of the cost (the shipped checkpoint:
the temporal Transformer 4.4 -> 2.1 ms, outputs bit-identical; `benchmarks/progress_bench.py`). A SigLIP encoder
(a transformers model) stays eager, as does everything with ``trace=False``; the batched `estimate` is always eager.

Streaming inference runs on one torch thread by default (`threads`): each step is one small frame pair, so more
threads only add synchronisation, and beside a simulator on a 2-core machine they oversubscribe the cores (one
measurement under load: 0.82 s per step on torch's default 2 threads, 0.12 s on one). torch's thread count is per
process, so `push` sets it for its own call and restores it after.
"""

from __future__ import annotations

import contextlib
import warnings
from collections import deque
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from harnesswam._optional import require
from harnesswam.errors import UserError
from harnesswam.progress.base import ProgressEstimate, ProgressModel
from harnesswam.progress.checkpoint import LoadedCheckpoint, load_checkpoint
from harnesswam.progress.kinds import EncoderKind
from harnesswam.progress.text import MiniLMEmbedder, canonical_prompt
from harnesswam.types import Observation

torch = require("torch", "train")

__all__ = ["ProgressEstimate", "ProgressEstimator", "ProgressModel"]


class ProgressEstimator(ProgressModel):
    """A loaded progress model with a prompt-embedding cache and a streaming frame cache (a `ProgressModel`)."""

    def __init__(self, loaded: LoadedCheckpoint, threads: int | None = 1, trace: bool = True) -> None:
        if threads is not None and (type(threads) is not int or threads < 1):
            raise UserError(f"progress estimator: threads must be a positive integer or None, got {threads!r}")
        self.threads = threads  # torch threads for push (None: leave torch's setting as it is)
        self.trace = trace  # push runs TorchScript traces of the network (module docstring)
        self.model = loaded.model.eval()
        self.record = loaded.record
        self.config = loaded.model.config
        self.vocab = {p: i for i, p in enumerate(self.config.vocab)}
        self._table = loaded.text_table
        self._extra: dict[str, torch.Tensor] = {}  # MiniLM embeddings of prompts outside the vocabulary
        self._minilm: MiniLMEmbedder | None = None
        self._prompt: str | None = None
        self._text: torch.Tensor | None = None
        self._cache: deque[torch.Tensor] = deque(maxlen=self.config.window)
        self._steps = 0
        self._parts = {"encode": _Encode(self.model), "heads": _Heads(self.model)}  # what push runs, as modules
        traced_parts = {"heads", "encode"} if _traceable(self.model) else {"heads"}
        self._trace_parts = traced_parts if trace else set()  # the parts push runs as traces
        self._traced: dict[tuple[Any, ...], Any] = {}  # (part, input shape, dtype) -> frozen TorchScript module

    @classmethod
    def load(cls, path: Path | str | None = None, threads: int | None = 1, trace: bool = True) -> ProgressEstimator:
        """Load a checkpoint; None loads the shipped tabletop checkpoint. `threads`, `trace`: the module docstring."""
        return cls(load_checkpoint(None if path is None else Path(path)), threads, trace)

    @property
    def window(self) -> int:
        return self.config.window

    def text_input(self, prompts: Sequence[str]) -> torch.Tensor:
        """Model text input for prompts: vocabulary indices (learned) or MiniLM embeddings (any prompt)."""
        keys = [canonical_prompt(p) for p in prompts]
        if self.model.text_embed is not None:
            unknown = [k for k in keys if k not in self.vocab]
            if unknown:
                raise UserError(
                    f"prompt(s) {unknown} are not in this checkpoint's vocabulary (learned text "
                    f"embedding); known prompts: {sorted(self.vocab)}"
                )
            return torch.tensor([self.vocab[k] for k in keys])
        missing = sorted({k for k in keys if k not in self.vocab and k not in self._extra})
        if missing:
            if self._minilm is None:
                self._minilm = MiniLMEmbedder()
            for k, e in zip(missing, self._minilm.embed(missing), strict=True):
                self._extra[k] = torch.from_numpy(e)
        return torch.stack([self._table[self.vocab[k]] if k in self.vocab else self._extra[k] for k in keys])

    def estimate(self, frames: np.ndarray, prompt: str | Sequence[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p, c, bins) for frames ``(L, V, H, W, 3)`` or ``(B, L, V, H, W, 3)`` uint8 (V = agent, wrist).

        Unbatched input gives p, c as 0-d arrays and bins ``(n_bins,)``; fewer than L frames are padded at the
        start by repeating the first frame."""
        x = np.asarray(frames)
        batched = x.ndim == 6
        if not batched:
            if x.ndim != 5:
                raise UserError(f"frames must be (L, V, H, W, 3) or (B, L, V, H, W, 3), got shape {x.shape}")
            x = x[None]
        prompts = [prompt] * x.shape[0] if isinstance(prompt, str) else list(prompt)
        if len(prompts) != x.shape[0]:
            raise UserError(f"{len(prompts)} prompts for a batch of {x.shape[0]} windows")
        b, length = x.shape[:2]
        if not 1 <= length <= self.window:
            raise UserError(f"a window holds 1..{self.window} timesteps, got {length}")
        with torch.no_grad():
            feats = self.model.encode_frames(
                torch.from_numpy(np.ascontiguousarray(x.reshape(b * length, *x.shape[2:])))
            )
            feats = feats.reshape(b, length, *feats.shape[1:])
            if length < self.window:
                feats = torch.cat([feats[:, :1].expand(-1, self.window - length, -1, -1), feats], dim=1)
            out = self.model(feats, self.text_input(prompts))
        p, c, bins = out.progress.numpy(), out.completion.numpy(), out.bins.numpy()
        return (p, c, bins) if batched else (p[0], c[0], bins[0])

    def reset(self, prompt: str) -> None:
        """Start a new skill with this prompt; clears the frame cache."""
        self._prompt = canonical_prompt(prompt)
        self._text = self.text_input([self._prompt])
        self._cache.clear()
        self._steps = 0

    def push(self, obs: Observation) -> ProgressEstimate:
        """Add the newest observation (both views) and estimate progress over the last L steps."""
        if self._text is None:
            raise UserError("call reset(prompt) before push(obs)")
        views = torch.from_numpy(np.ascontiguousarray(np.stack([obs.agent_rgb, obs.wrist_rgb])[None]))
        with torch.no_grad(), _torch_threads(self.threads):
            feat = self._run("encode", views)[0]
            if not self._cache:
                self._cache.extend([feat] * self.window)
            else:
                self._cache.append(feat)
            feats = torch.stack(list(self._cache))[None]
            progress, completion_logit, bin_logits = self._run("heads", feats, self._text)
        self._steps += 1
        return ProgressEstimate(
            progress=float(progress[0]),
            completion=float(torch.sigmoid(completion_logit)[0]),
            bins=tuple(float(v) for v in torch.softmax(bin_logits, dim=-1)[0]),
            step=self._steps,
        )

    def _run(self, part: str, *inputs: torch.Tensor) -> Any:
        """Run one part of `push` on `inputs`: its frozen trace for these shapes and dtypes (traced on first use),
        or the eager module when that part is not traced."""
        module = self._parts[part]
        if part not in self._trace_parts:
            return module(*inputs)
        key = (part, *((tuple(x.shape), x.dtype) for x in inputs))
        traced = self._traced.get(key)
        if traced is None:
            with warnings.catch_warnings():
                # Shape checks in the modules become constants of the trace, which is what a per-shape trace wants;
                # torch 2.13 (pinned) marks TorchScript deprecated in favour of torch.compile, whose compile
                # per worker process costs more than an evaluation episode here.
                warnings.simplefilter("ignore", torch.jit.TracerWarning)
                warnings.simplefilter("ignore", DeprecationWarning)
                traced = torch.jit.freeze(torch.jit.trace(module.eval(), inputs, check_trace=False))
            self._traced[key] = traced
        return traced(*inputs)


class _Encode(torch.nn.Module):
    """``ProgressNet.encode_frames`` as a module, for tracing."""

    def __init__(self, net: Any) -> None:
        super().__init__()
        self.net = net

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        return self.net.encode_frames(frames)


class _Heads(torch.nn.Module):
    """``ProgressNet.forward`` returning its three raw heads as a tuple, for tracing."""

    def __init__(self, net: Any) -> None:
        super().__init__()
        self.net = net

    def forward(self, feats: torch.Tensor, text: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        out = self.net(feats, text)
        return out.progress, out.completion_logit, out.bin_logits


def _traceable(net: Any) -> bool:
    """Whether the network's image encoder is one of ours (traced); SigLIP's transformers model stays eager."""
    return net.config.encoder.kind in (EncoderKind.CNN, EncoderKind.MOBILENET)


@contextlib.contextmanager
def _torch_threads(n: int | None) -> Iterator[None]:
    """Run the block on `n` torch threads (None: as set), restoring the process's setting after."""
    before = torch.get_num_threads()
    if n is None or n == before:
        yield
        return
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)
