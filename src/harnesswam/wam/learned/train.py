"""`harnesswam train-wam`: behaviour cloning of the learned WAM (L1 on the chunk, masked past the segment or
episode end), AdamW with cosine decay, an episode split with its seed recorded, best-by-validation checkpoint
written atomically after every epoch, and a resumable run state beside it."""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from harnesswam._optional import require
from harnesswam.errors import UserError
from harnesswam.progress.checkpoint import atomic_save
from harnesswam.progress.data import read_segments
from harnesswam.progress.evaluate import segments_fingerprint
from harnesswam.progress.text import MiniLMEmbedder, build_vocab
from harnesswam.progress.train import _lr_at, check_train_output, dataset_record, load_resume, resume_path
from harnesswam.wam.learned import checkpoint
from harnesswam.wam.learned.data import Conditioning, SampleTable, load_frames, prompts_of
from harnesswam.wam.learned.model import LearnedWAMConfig, LearnedWAMNet

torch = require("torch", "train")
tqdm = require("tqdm", "train").tqdm

VAL_SAMPLES = 1024  # validation samples evaluated per epoch (evenly strided over the validation table)


@dataclass(frozen=True)
class WAMTrainConfig:
    """Everything a training run depends on (stored in the checkpoint)."""

    conditioning: Conditioning = Conditioning.SKILL  # skill segments or whole episodes
    epochs: int = 10  # passes over the training samples
    steps_per_epoch: int | None = None  # optimiser steps per epoch (None: one pass over the training samples)
    lr: float = 3e-4  # AdamW peak learning rate (cosine decay after a short warm-up)
    weight_decay: float = 0.01  # AdamW weight decay
    batch_size: int = 32  # samples per step
    val_fraction: float = 0.15  # episodes held out for checkpoint selection (at least one)
    seed: int = 0  # split, initialisation and sampling seed
    threads: int = 2  # torch CPU threads
    model: LearnedWAMConfig = field(default_factory=LearnedWAMConfig)  # architecture (context L, horizon H)

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data["model"] = self.model.to_json()
        return json.loads(json.dumps(data))


def check_config(config: WAMTrainConfig) -> None:
    """Raise UserError naming the first option that cannot train (checked before any data is read)."""
    if not (math.isfinite(config.lr) and config.lr > 0):
        raise UserError(f"--lr must be a positive number, got {config.lr}")
    for flag, value in (
        ("--epochs", config.epochs),
        ("--batch-size", config.batch_size),
        ("--threads", config.threads),
        ("--context", config.model.context),
        ("--horizon", config.model.horizon),
    ):
        if value < 1:
            raise UserError(f"{flag} must be at least 1, got {value}")
    if config.steps_per_epoch is not None and config.steps_per_epoch < 1:
        raise UserError(f"--steps-per-epoch must be at least 1, got {config.steps_per_epoch}")
    try:
        config.model.check()
    except ValueError as exc:
        raise UserError(f"model config: {exc}") from None


def split_by_episode(n: int, val_fraction: float, seed: int) -> dict[str, list[int]]:
    """Seeded train / val split of episode positions (the progress estimator's order, no test split)."""
    if n < 2:
        raise UserError(f"need at least 2 episodes to split into train and validation, the dataset has {n}")
    order = np.random.default_rng(seed).permutation(n).tolist()
    n_val = min(n - 1, max(1, round(val_fraction * n)))
    return {"val": sorted(order[:n_val]), "train": sorted(order[n_val:])}


def l1_loss(net: LearnedWAMNet, batch: Any, text_table: torch.Tensor) -> torch.Tensor:
    """Masked L1 between the predicted and the target chunk, in the network's normalised units."""
    pred = net(batch.views, batch.states, text_table[batch.prompts])
    joints = (batch.targets[..., :7] - batch.q[:, None]) / net.delta_scale
    target = torch.cat([joints, batch.targets[..., 7:]], dim=-1)
    mask = batch.mask[..., None].expand_as(pred).float()
    return ((pred - target).abs() * mask).sum() / mask.sum().clamp_min(1.0)


def _val_loss(net: LearnedWAMNet, table: SampleTable, text_table: torch.Tensor, batch_size: int) -> float:
    net.eval()
    rows = torch.linspace(0, len(table) - 1, min(len(table), VAL_SAMPLES)).round().long()
    total, count = 0.0, 0
    with torch.no_grad():
        for chunk in rows.split(batch_size):
            b = table.batch(chunk, net.config.context, net.config.horizon)
            total += float(l1_loss(net, b, text_table)) * len(chunk)
            count += len(chunk)
    return total / count


@dataclass(frozen=True)
class WAMTrainResult:
    """What a finished run reports."""

    checkpoint: Path
    best_epoch: int
    val_l1: float
    parameters: int
    samples: dict[str, int]
    seconds: float


def train_wam(
    data: Path,
    out: Path,
    config: WAMTrainConfig,
    *,
    resume: bool = False,
    force: bool = False,
    cache_dir: Path | None = None,
    show_progress: bool = True,
) -> WAMTrainResult:
    """Train on ``data`` and write the best checkpoint (lowest validation L1) to ``out``; an existing ``out`` (or a
    saved run beside it) is replaced only with ``force``, or continued with ``resume``."""
    t0 = time.time()
    out = Path(out)
    check_config(config)
    check_train_output(out, resume=resume, force=force)
    torch.set_num_threads(config.threads)
    ds, segments = read_segments(Path(data))
    split = split_by_episode(len(ds), config.val_fraction, config.seed)
    fingerprint = f"{segments_fingerprint(segments)}-{config.conditioning.value}"
    vocab = build_vocab(prompts_of(ds, segments, config.conditioning))
    frames = load_frames(ds, range(len(ds)), config.model.image_size, cache_dir, segments_fingerprint(segments))
    tables = {k: SampleTable(ds, segments, v, frames, config.conditioning, vocab) for k, v in split.items()}
    text_table = torch.from_numpy(MiniLMEmbedder().embed(vocab))
    torch.manual_seed(config.seed)
    net = LearnedWAMNet(config.model)
    net.set_normalisation(
        frames.states[tables["train"].table[:, 0]], tables["train"].joint_deltas(config.model.horizon)
    )
    opt = torch.optim.AdamW(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    rng = np.random.default_rng(config.seed)
    steps = config.steps_per_epoch or max(1, len(tables["train"]) // config.batch_size)
    state: dict[str, Any] = {"epoch": 0, "best": float("inf"), "best_epoch": -1, "best_state": None, "history": []}
    if resume:
        saved = load_resume(out, fingerprint, config, "dataset or conditioning")
        net.load_state_dict(saved["model"])
        opt.load_state_dict(saved["optimizer"])
        rng.bit_generator.state = saved["rng"]
        state = {k: saved[k] for k in state}
    dataset = {**dataset_record(data, ds, fingerprint, len(segments)), "image_size": frames.image_size}
    record = {"train_config": config.to_json(), "split": split, "split_seed": config.seed, "dataset": dataset}
    for epoch in range(state["epoch"], config.epochs):
        net.train()
        running = float("nan")
        bar = tqdm(range(steps), desc=f"epoch {epoch + 1}/{config.epochs}", disable=not show_progress)
        for i in bar:
            for g in opt.param_groups:
                g["lr"] = _lr_at(epoch * steps + i, steps * config.epochs, config.lr)
            b = tables["train"].sample(rng, config.batch_size, config.model.context, config.model.horizon)
            loss = l1_loss(net, b, text_table)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
            opt.step()
            value = float(loss.detach())
            running = value if i == 0 else 0.95 * running + 0.05 * value
            bar.set_postfix(l1=f"{running:.3f}")
        val = _val_loss(net, tables["val"], text_table, config.batch_size)
        state["history"].append({"epoch": epoch + 1, "train_l1": running, "val_l1": val})
        if show_progress:
            tqdm.write(f"epoch {epoch + 1}: train L1 {running:.4f}  val L1 {val:.4f}", sys.stderr)  # stdout: the JSON
        if val < state["best"]:
            best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
            state.update(best=val, best_epoch=epoch + 1, best_state=best_state)
        state["epoch"] = epoch + 1
        checkpoint.save(
            out,
            net,
            config.conditioning,
            vocab,
            text_table,
            state=state["best_state"],
            **record,
            metrics={"val_l1": state["best"]},
            epoch=state["best_epoch"],
            history=state["history"],
        )
        resume_doc = {
            **state,
            "model": net.state_dict(),
            "optimizer": opt.state_dict(),
            "rng": rng.bit_generator.state,
            "fingerprint": fingerprint,
            "train_config": config.to_json(),
        }
        atomic_save(resume_doc, resume_path(out), force=True)
    return WAMTrainResult(
        checkpoint=out,
        best_epoch=state["best_epoch"],
        val_l1=state["best"],
        parameters=net.n_parameters(),
        samples={k: len(t) for k, t in tables.items()},
        seconds=time.time() - t0,
    )


def with_model(config: WAMTrainConfig, **model: Any) -> WAMTrainConfig:
    """``config`` with the given model fields replaced."""
    return replace(config, model=replace(config.model, **model))
