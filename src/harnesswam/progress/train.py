"""Train F_phi on the skill segments of a LeRobot v3 dataset: AdamW, episode split, best-by-validation-MAE
checkpoint, resumable, with a tqdm bar showing loss and ETA."""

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
from harnesswam.data.paths import check_output_path
from harnesswam.errors import OutputExistsError, UserError
from harnesswam.progress.checkpoint import atomic_save, save_checkpoint
from harnesswam.progress.data import (
    FrameStore,
    LabelConfig,
    SegmentTable,
    read_segments,
    split_episodes,
)
from harnesswam.progress.encoders import EncoderKind, mobilenet_weights_path
from harnesswam.progress.evaluate import (
    ProgressMetrics,
    load_frame_store,
    predict_table,
    progress_metrics,
    segments_fingerprint,
    text_inputs,
    window_features,
)
from harnesswam.progress.losses import LossConfig, progress_loss
from harnesswam.progress.model import ProgressModelConfig, ProgressNet
from harnesswam.progress.text import MiniLMEmbedder, TextKind, build_vocab

torch = require("torch", "train")
tqdm = require("tqdm", "train").tqdm

MIN_IMAGE_SIZE, MAX_IMAGE_SIZE = 16, 1024  # encoder input resolution (pixels)


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on (stored in the checkpoint)."""

    encoder: EncoderKind = EncoderKind.CNN  # image encoder (the from-scratch CNN measured best)
    text: TextKind = TextKind.MINILM  # prompt embedding
    image_size: int = 64  # encoder input resolution
    siglip_path: str | None = None  # local SigLIP2 weights (encoder=siglip only)
    epochs: int = 8  # passes over the training frames
    lr: float = 1e-3  # AdamW peak learning rate (cosine decay after a short warm-up)
    weight_decay: float = 0.05  # AdamW weight decay
    groups: int = 16  # G: segment groups per batch
    group_size: int = 8  # S: consecutive windows per group (the temporal loss terms compare them)
    endpoint_prob: float = 0.25  # share of groups anchored at a segment's start or end
    failed_fraction: float | None = None  # share of groups drawn from failed segments (None: uniform over segments)
    val_fraction: float = 0.15  # episodes held out for checkpoint selection
    test_fraction: float = 0.15  # episodes held out for the reported metrics
    seed: int = 0  # split, initialisation and sampling seed
    threads: int = 2  # torch CPU threads
    loss: LossConfig = field(default_factory=LossConfig)  # weights of the six terms
    labels: LabelConfig = field(default_factory=LabelConfig)  # label derivation
    model: ProgressModelConfig = field(default_factory=ProgressModelConfig)  # architecture; encoder/text/vocab set here

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data["model"] = self.model.to_json()
        return json.loads(json.dumps(data))  # enums -> their string values


@dataclass(frozen=True)
class TrainResult:
    """What a finished run reports."""

    checkpoint: Path
    best_epoch: int
    val: ProgressMetrics
    seconds: float


def resume_path(out: Path) -> Path:
    """Where a training run written to `out` keeps its resumable state."""
    return out.with_name(out.name + ".resume")


def _set_normalisation(model: ProgressNet, store: FrameStore, train: SegmentTable) -> None:
    if model.trainable_encoder:
        return
    idx = torch.from_numpy(np.unique(np.concatenate([w[:, -1] for w in train.windows])))
    feats = store.inputs[idx].float()
    model.feat_mean.copy_(feats.mean(0))
    model.feat_std.copy_(feats.std(0).clamp_min(1e-3))


def _lr_at(step: int, total: int, peak: float) -> float:
    warm = max(1, total // 20)
    if step < warm:
        return peak * (step + 1) / warm
    return peak * 0.5 * (1.0 + math.cos(math.pi * (step - warm) / max(1, total - warm)))


@dataclass
class _Run:
    """Everything built before the first step: resolved config, model, encoded frames, split tables."""

    config: TrainConfig
    model: ProgressNet
    text_table: torch.Tensor | None
    store: FrameStore
    train: SegmentTable
    val: SegmentTable
    split: dict[str, list[int]]
    fingerprint: str
    n_segments: int
    dataset: dict[str, Any]  # what identifies the training data (`dataset_record`)


def dataset_record(data: Path, ds: Any, fingerprint: str, n_segments: int) -> dict[str, Any]:
    """What a checkpoint stores about its training data: the dataset's name (not its machine-local path), the
    fingerprint of its segment annotations, its segment and episode counts, the env seed of every episode (in
    episode order; None for a dataset that records none) and its render version."""
    seeds = ds.episode_seeds()
    return {
        "name": Path(data).resolve().name,
        "fingerprint": fingerprint,
        "segments": n_segments,
        "episodes": len(ds),
        "seeds": None if seeds is None else list(seeds),
        "render_version": ds.render_version,
    }


def _prepare(data: Path, config: TrainConfig, cache_dir: Path | None) -> _Run:
    ds, segments = read_segments(Path(data))
    episodes = sorted({s.episode for s in segments})
    split = split_episodes(len(episodes), config.val_fraction, config.test_fraction, config.seed)
    split = {k: [episodes[i] for i in v] for k, v in split.items()}
    vocab = build_vocab([s.prompt for s in segments])
    enc = replace(
        config.model.encoder, kind=config.encoder, image_size=config.image_size, siglip_path=config.siglip_path
    )
    config = replace(config, model=replace(config.model, encoder=enc, text=config.text, vocab=vocab))
    torch.manual_seed(config.seed)
    model = ProgressNet(config.model)
    text_table = torch.from_numpy(MiniLMEmbedder().embed(vocab)) if config.text is TextKind.MINILM else None
    fingerprint = segments_fingerprint(segments)
    store = load_frame_store(ds, episodes, model, fingerprint, cache_dir)
    tables = {}
    for name, eps in split.items():
        segs = [s for s in segments if s.episode in set(eps)]
        if segs:
            tables[name] = SegmentTable(segs, store, vocab, config.labels, config.model.window, config.model.n_bins)
    if "train" not in tables or "val" not in tables:
        raise UserError(f"{data}: too few episodes with segments to form train and validation splits")
    _set_normalisation(model, store, tables["train"])
    record = dataset_record(data, ds, fingerprint, len(segments))
    return _Run(
        config, model, text_table, store, tables["train"], tables["val"], split, fingerprint, len(segments), record
    )


def _train_epoch(run: _Run, opt: Any, rng: np.random.Generator, epoch: int, steps: int, show: bool) -> float:
    cfg, model = run.config, run.model
    params = [p for p in model.parameters() if p.requires_grad]
    model.train()
    running = float("nan")
    bar = tqdm(range(steps), desc=f"epoch {epoch + 1}/{cfg.epochs}", disable=not show)
    for i in bar:
        for g in opt.param_groups:
            g["lr"] = _lr_at(epoch * steps + i, steps * cfg.epochs, cfg.lr)
        batch = run.train.sample(rng, cfg.groups, cfg.group_size, cfg.endpoint_prob, cfg.failed_fraction)
        out = model(window_features(model, run.store, batch.frames), text_inputs(model, batch.prompts, run.text_table))
        loss, terms = progress_loss(out, batch.targets, cfg.loss)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        value = float(loss.detach())
        running = value if i == 0 else 0.95 * running + 0.05 * value
        bar.set_postfix(loss=f"{running:.3f}", reg=f"{terms['reg']:.3f}", succ=f"{terms['success']:.3f}")
    return running


def train_progress(
    data: Path,
    out: Path,
    config: TrainConfig,
    resume: bool = False,
    cache_dir: Path | None = None,
    show_progress: bool = True,
    force: bool = False,
) -> TrainResult:
    """Train on ``data`` and write the best checkpoint (lowest validation progress MAE) to ``out``; an existing
    ``out`` (or a saved run beside it) is replaced only with ``force``, or continued with ``resume``."""
    t0 = time.time()
    out = Path(out)
    check_train_config(config)
    check_train_output(out, resume=resume, force=force)
    torch.set_num_threads(config.threads)
    run = _prepare(data, config, cache_dir)
    config, model = run.config, run.model
    opt = torch.optim.AdamW(
        [p for p in model.parameters() if p.requires_grad], lr=config.lr, weight_decay=config.weight_decay
    )
    steps = max(1, run.train.n_frames // (config.groups * config.group_size))
    rng = np.random.default_rng(config.seed)
    state = {"epoch": 0, "best": float("inf"), "best_epoch": -1, "best_metrics": {}, "best_state": None, "history": []}
    if resume:
        saved = load_resume(out, run.fingerprint, config)
        model.load_state_dict(saved["model"])
        opt.load_state_dict(saved["optimizer"])
        rng.bit_generator.state = saved["rng"]
        state = {k: saved[k] for k in state}
    record = {
        "labels": asdict(config.labels),
        "train_config": config.to_json(),
        "split": run.split,
        "dataset": run.dataset,
    }
    if config.failed_fraction is not None and not run.train.failed_ids.size and show_progress:
        tqdm.write(
            "failed_fraction: no failed segments in the training split, segments are drawn uniformly", sys.stderr
        )
    for epoch in range(state["epoch"], config.epochs):
        loss = _train_epoch(run, opt, rng, epoch, steps, show_progress)
        metrics = progress_metrics(predict_table(model, run.val, run.store, run.text_table))
        state["history"].append({"epoch": epoch + 1, "loss": loss, **metrics.to_json()})
        if show_progress:
            tqdm.write(
                f"epoch {epoch + 1}: val MAE {metrics.mae:.4f}  AUROC {metrics.completion_auroc:.4f}  "
                f"event P/R {metrics.event_precision:.3f}/{metrics.event_recall:.3f}  "
                f"false completions {metrics.false_completion_rate:.3f} of {metrics.n_failed} failed",
                sys.stderr,  # stdout carries only the command's JSON
            )
        if metrics.mae < state["best"]:
            state.update(
                best=metrics.mae,
                best_epoch=epoch + 1,
                best_metrics=metrics.to_json(),
                best_state={k: v.detach().clone() for k, v in model.head_state_dict().items()},
            )
        state["epoch"] = epoch + 1
        save_checkpoint(
            out,
            model,
            run.text_table,
            state=state["best_state"],
            **record,
            metrics={"val": state["best_metrics"]},
            epoch=state["best_epoch"],
            history=state["history"],
            force=True,
        )
        atomic_save(
            {
                **state,
                "model": model.state_dict(),
                "optimizer": opt.state_dict(),
                "rng": rng.bit_generator.state,
                "fingerprint": run.fingerprint,
                "train_config": config.to_json(),
            },
            resume_path(out),
            force=True,
        )
    return TrainResult(
        checkpoint=out,
        best_epoch=state["best_epoch"],
        val=ProgressMetrics(**state["best_metrics"]),
        seconds=time.time() - t0,
    )


def check_train_config(config: TrainConfig) -> None:
    """Raise UserError naming the first option that cannot train (checked before any data is read)."""
    if not (math.isfinite(config.lr) and config.lr > 0):
        raise UserError(f"--lr must be a positive number, got {config.lr}")
    if not MIN_IMAGE_SIZE <= config.image_size <= MAX_IMAGE_SIZE:
        raise UserError(f"--image-size must be in {MIN_IMAGE_SIZE}..{MAX_IMAGE_SIZE} pixels, got {config.image_size}")
    if config.epochs < 1 or config.threads < 1:
        raise UserError(f"--epochs and --threads must be at least 1, got {config.epochs} and {config.threads}")
    if config.failed_fraction is not None and not 0.0 <= config.failed_fraction <= 1.0:
        raise UserError(f"--failed-fraction must be in [0, 1], got {config.failed_fraction}")
    if config.encoder is EncoderKind.MOBILENET:
        mobilenet_weights_path()  # a missing weights package says how to install it now, not after the data loads


def check_train_output(out: Path, *, resume: bool, force: bool) -> None:
    """Raise UserError unless ``out`` can take the checkpoint: a creatable path, not a directory, not an existing
    file (unless ``force`` or ``resume``), and no saved run beside it that would be lost."""
    check_output_path(out)
    if out.is_dir():
        raise UserError(f"--out {out} is a directory; name the checkpoint file to write")
    if resume or force:
        return
    if out.exists():
        raise OutputExistsError(out)
    if resume_path(out).exists():
        saved = resume_path(out)
        raise UserError(f"--out {out}: a saved run {saved} exists; continue it with --resume or pass --force")


def load_resume(out: Path, fingerprint: str, config: Any, data: str = "dataset") -> dict[str, Any]:
    """The saved state of the run `out` (`resume_path`), refused in one line unless it was trained on the same
    `data` (its segments' `fingerprint`) with the same `config` (a train config with `to_json`; epochs may grow)."""
    path = resume_path(out)
    if not path.is_file():
        raise UserError(f"--resume: no training state at {path} (start without --resume)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # torch's message proposes unsafe loading: never pass it on
        raise UserError(f"--resume: {path} is not a readable training state") from None
    if not isinstance(state, dict) or "fingerprint" not in state or "train_config" not in state:
        raise UserError(f"--resume: {path} is not a HarnessWAM training state")
    if state["fingerprint"] != fingerprint:
        raise UserError(f"--resume: {path} was trained on a different {data}")
    stored = {k: v for k, v in state["train_config"].items() if k != "epochs"}
    current = {k: v for k, v in config.to_json().items() if k != "epochs"}
    if stored != current:
        diff = sorted(k for k in current if stored.get(k) != current[k])
        raise UserError(f"--resume: the training config differs from the saved run in {diff}")
    return state
