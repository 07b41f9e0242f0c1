"""CLI commands of the progress estimator: `train-progress` and `eval-progress`."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from harnesswam.commands._output import print_json
from harnesswam.progress.kinds import EncoderKind, Split
from harnesswam.progress.text import TextKind


def register(app: typer.Typer) -> None:
    """Add this area's commands to `app`."""
    app.command("train-progress", help="Train the progress estimator on a LeRobot v3 dataset with skill segments.")(
        train_progress_cmd
    )
    app.command("eval-progress", help="Held-out metrics of a progress checkpoint (MAE, AUROC, milestone events).")(
        eval_progress_cmd
    )


def train_progress_cmd(
    data: Path = typer.Option(..., "--data", help="LeRobot v3 dataset directory with subtask annotations."),
    out: Path = typer.Option(..., "--out", help="Checkpoint file to write (best validation progress MAE)."),
    encoder: EncoderKind = typer.Option(EncoderKind.CNN, "--encoder", help="Image encoder."),
    text: TextKind = typer.Option(TextKind.MINILM, "--text", help="Prompt embedding."),
    epochs: int = typer.Option(8, "--epochs", min=1, help="Training epochs."),
    image_size: int = typer.Option(64, "--image-size", help="Encoder input resolution (pixels, 16..1024)."),
    lr: float = typer.Option(1e-3, "--lr", help="AdamW peak learning rate."),
    failed_fraction: float | None = typer.Option(
        None,
        "--failed-fraction",
        min=0.0,
        max=1.0,
        help="Share of each batch's groups drawn from failed segments (default: uniform over segments).",
    ),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of the episode split, initialisation and sampling."),
    threads: int = typer.Option(2, "--threads", min=1, help="torch CPU threads."),
    siglip_path: Path | None = typer.Option(None, "--siglip-path", help="Local SigLIP2 weights (encoder=siglip)."),
    cache_dir: Path | None = typer.Option(None, "--cache-dir", help="Reuse encoded frames across runs here."),
    resume: bool = typer.Option(False, "--resume", help="Continue the run saved beside --out."),
    force: bool = typer.Option(False, "--force", help="Replace an existing checkpoint (and saved run) at --out."),
) -> None:
    """Train F_phi and print the validation metrics of the selected checkpoint."""
    from harnesswam.progress.train import TrainConfig, train_progress

    config = TrainConfig(
        encoder=encoder,
        text=text,
        epochs=epochs,
        image_size=image_size,
        lr=lr,
        failed_fraction=failed_fraction,
        seed=seed,
        threads=threads,
        siglip_path=None if siglip_path is None else str(siglip_path),
    )
    result = train_progress(data, out, config, resume=resume, cache_dir=cache_dir, force=force)
    print_json(
        {
            "checkpoint": str(result.checkpoint),
            "best_epoch": result.best_epoch,
            "seconds": round(result.seconds, 1),
            "val": result.val.to_json(),
        }
    )


def eval_progress_cmd(
    data: Path = typer.Option(..., "--data", help="LeRobot v3 dataset directory with subtask annotations."),
    ckpt: Path | None = typer.Option(None, "--ckpt", help="Checkpoint (default: the shipped tabletop one)."),
    split: Split = typer.Option(
        Split.AUTO,
        "--split",
        help="auto: the checkpoint's test split on its own dataset, every episode of any other; "
        "test / val / train: the checkpoint's split (its own dataset only); all: every episode.",
    ),
    tolerance: int = typer.Option(10, "--tolerance", min=0, help="Steps a completion event may be off the end."),
    threads: int = typer.Option(2, "--threads", min=1, help="torch CPU threads."),
    cache_dir: Path | None = typer.Option(None, "--cache-dir", help="Encoded frames written by train-progress."),
) -> None:
    """Print held-out metrics as JSON (null where a metric is undefined, e.g. no failed segments)."""
    from harnesswam._optional import require
    from harnesswam.progress.evaluate import evaluate_checkpoint

    require("torch", "train").set_num_threads(threads)
    metrics = evaluate_checkpoint(
        data,
        ckpt,
        split=split,
        tolerance=tolerance,
        show_progress=True,
        cache_dir=cache_dir,
        notify=lambda line: print(f"harnesswam: {line}", file=sys.stderr),
    )
    print_json(metrics.to_json())
