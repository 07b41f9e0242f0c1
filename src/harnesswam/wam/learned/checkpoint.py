"""Learned-WAM checkpoints: one torch file with the model config, weights (normalisation included), the prompt
vocabulary and its MiniLM embeddings, the conditioning, and the training records (config, split, dataset seeds,
metrics). `load` rebuilds the network or raises one UserError line saying what is wrong with the file."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harnesswam._optional import require
from harnesswam.errors import UserError
from harnesswam.progress.checkpoint import atomic_save
from harnesswam.progress.text import MINILM_DIM
from harnesswam.wam.learned.data import Conditioning
from harnesswam.wam.learned.model import LearnedWAMConfig, LearnedWAMNet

torch = require("torch", "train")

FORMAT = "harnesswam.learned-wam/v1"


@dataclass(frozen=True)
class LoadedWAM:
    """A checkpoint rebuilt into a network (eval mode) plus its records."""

    net: LearnedWAMNet
    conditioning: Conditioning
    vocab: tuple[str, ...]  # canonical prompts seen in training
    text_table: torch.Tensor  # (len(vocab), 384) MiniLM embeddings of the vocabulary
    record: dict[str, Any]  # train_config, split, dataset, metrics, epoch, history

    @property
    def training_seeds(self) -> tuple[int, ...] | None:
        """The env seeds of its training dataset's episodes (None when that dataset recorded none)."""
        seeds = self.record.get("dataset", {}).get("seeds")
        return None if seeds is None else tuple(int(s) for s in seeds)

    @property
    def image_size(self) -> int:
        """The camera resolution of its training frames."""
        return int(self.record.get("dataset", {}).get("image_size", self.net.config.image_size))


def save(
    path: Path,
    net: LearnedWAMNet,
    conditioning: Conditioning,
    vocab: tuple[str, ...],
    text_table: torch.Tensor,
    state: dict[str, torch.Tensor] | None = None,
    **record: Any,
) -> None:
    """Write a loadable checkpoint atomically (``state``: weights to store instead of the network's current)."""
    doc = {
        "format": FORMAT,
        "model_config": net.config.to_json(),
        "state_dict": net.state_dict() if state is None else state,
        "conditioning": conditioning.value,
        "vocab": list(vocab),
        "text_table": text_table,
        **record,
    }
    atomic_save(doc, Path(path), force=True)


def load(path: Path) -> LoadedWAM:
    """Read a checkpoint written by `save` (weights_only) and rebuild its network in eval mode."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"learned-WAM checkpoint not found: {path}")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # torch's message proposes unsafe loading (weights_only=False): never pass it on
        raise _foreign(path, "not a readable torch file (truncated, or written by another program)") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        found = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise _foreign(path, f"format is {found!r}, expected {FORMAT!r}")
    for key in ("model_config", "state_dict", "conditioning", "vocab", "text_table"):
        if key not in data:
            raise _foreign(path, f"{key!r} is missing")
    try:
        net = LearnedWAMNet(LearnedWAMConfig.from_json(data["model_config"]))
        conditioning = Conditioning(data["conditioning"])
    except (ValueError, TypeError, KeyError) as exc:
        raise _foreign(path, f"bad model_config or conditioning ({str(exc).splitlines()[0]})") from None
    state = data["state_dict"]
    expected = net.state_dict()
    if not isinstance(state, dict) or set(state) != set(expected):
        raise _foreign(path, "state_dict does not hold the weights of its model_config")
    for key, want in expected.items():
        if not isinstance(state[key], torch.Tensor) or tuple(state[key].shape) != tuple(want.shape):
            raise _foreign(path, f"weight {key!r} does not have shape {tuple(want.shape)}")
    net.load_state_dict(state)
    net.eval()
    vocab, table = tuple(str(v) for v in data["vocab"]), data["text_table"]
    if not isinstance(table, torch.Tensor) or tuple(table.shape) != (len(vocab), MINILM_DIM):
        raise _foreign(path, f"text_table must have shape ({len(vocab)}, {MINILM_DIM})")
    skip = ("format", "model_config", "state_dict", "conditioning", "vocab", "text_table")
    record = {k: v for k, v in data.items() if k not in skip}
    return LoadedWAM(net, conditioning, vocab, table, record)


def _foreign(path: Path, why: str) -> UserError:
    return UserError(f"{path}: not a learned-WAM checkpoint: {why}")
