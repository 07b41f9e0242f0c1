"""Progress checkpoints: one torch file holding the model config, head weights, feature normalisation (in the
state dict), prompt vocabulary and its text embeddings, label config, split, metrics and training state."""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harnesswam._optional import require
from harnesswam.errors import UserError
from harnesswam.progress.model import ProgressModelConfig, ProgressNet
from harnesswam.progress.text import TextKind

torch = require("torch", "train")

FORMAT = "harnesswam.progress/v1"
SHIPPED = Path(__file__).parent / "checkpoints" / "tabletop.pt"


@dataclass(frozen=True)
class LoadedCheckpoint:
    """A checkpoint rebuilt into a model (eval mode) plus its stored records."""

    model: ProgressNet
    text_table: torch.Tensor | None  # (len(vocab), 384) MiniLM embeddings of the vocabulary, or None (learned)
    record: dict[str, Any]  # everything else stored: labels, split, metrics, train config, dataset, epoch


def atomic_save(obj: Any, path: Path) -> None:
    """torch.save to a temp file beside ``path`` and rename it into place."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(fd)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; a checkpoint gets a normal file's permissions
        torch.save(obj, tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_checkpoint(
    path: Path,
    model: ProgressNet,
    text_table: torch.Tensor | None,
    state: dict[str, torch.Tensor] | None = None,
    **record: Any,
) -> None:
    """Write a loadable checkpoint atomically (``state``: head weights to store instead of the model's current)."""
    atomic_save(
        {
            "format": FORMAT,
            "model_config": model.config.to_json(),
            "state_dict": model.head_state_dict() if state is None else state,
            "text_table": text_table,
            **record,
        },
        path,
    )


def load_checkpoint(path: Path | None = None) -> LoadedCheckpoint:
    """Read a checkpoint (None: the shipped tabletop checkpoint) and rebuild its model in eval mode."""
    path = Path(path) if path is not None else SHIPPED
    if not path.is_file():
        raise UserError(f"progress checkpoint not found: {path}")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a truncated or foreign file: say which
        raise UserError(f"{path} is not a readable progress checkpoint ({type(exc).__name__}: {exc})") from exc
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise UserError(f"{path} is not a progress checkpoint (expected format {FORMAT!r})")
    config = ProgressModelConfig.from_json(data["model_config"])
    model = ProgressNet(config)
    model.load_head_state_dict(data["state_dict"])
    model.eval()
    table = data.get("text_table")
    if config.text is TextKind.MINILM and table is None:
        raise UserError(f"{path}: a MiniLM checkpoint must store the text embeddings of its vocabulary")
    record = {k: v for k, v in data.items() if k not in ("format", "model_config", "state_dict", "text_table")}
    return LoadedCheckpoint(model=model, text_table=table, record=record)
