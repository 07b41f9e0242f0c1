"""Training, resuming and evaluating on a synthetic LeRobot v3 dataset written by the project's writer."""

import json
import os
from dataclasses import replace

import pytest
import torch

from harnesswam.cli import main
from harnesswam.errors import UserError
from harnesswam.progress.checkpoint import load_checkpoint
from harnesswam.progress.evaluate import evaluate_checkpoint
from harnesswam.progress.train import train_progress


def test_training_learns_progress_and_stores_its_records(trained, synthetic_dataset, small_config):
    ckpt = load_checkpoint(trained.checkpoint)
    rec = ckpt.record
    assert set(rec["split"]) == {"train", "val", "test"} and len(rec["split"]["test"]) == 2
    assert not set(rec["split"]["train"]) & set(rec["split"]["test"] + rec["split"]["val"])
    assert ckpt.model.config.vocab == ("open the top drawer", "pick up the red cube")
    history = rec["history"]
    assert len(history) == small_config.epochs
    assert rec["metrics"]["val"]["mae"] == min(h["mae"] for h in history)  # best-by-validation selection
    assert history[-1]["mae"] < history[0]["mae"]
    test = evaluate_checkpoint(synthetic_dataset, trained.checkpoint, split="test")
    test_episodes = rec["split"]["test"]
    failed = sum(ep % 3 == 2 for ep in test_episodes)  # write_synthetic fails the second skill of every third
    assert (test.n_success, test.n_failed) == (2 * len(test_episodes) - failed, failed)
    assert test.mae < 0.15
    every = evaluate_checkpoint(synthetic_dataset, trained.checkpoint, split="all")
    assert (every.n_success, every.n_failed) == (14, 2), "8 episodes x 2 segments; episodes 2 and 5 fail"
    assert every.false_by_outcome.keys() == {"missed_grasp"} and every.false_by_outcome["missed_grasp"][1] == 2
    umask = os.umask(0)
    os.umask(umask)
    assert trained.checkpoint.stat().st_mode & 0o777 == 0o666 & ~umask, "a normal file, not mkstemp's 0600"


def test_resume_continues_the_saved_run(synthetic_dataset, tmp_path, small_config):
    out = tmp_path / "r.pt"
    cfg = replace(small_config, epochs=2)
    train_progress(synthetic_dataset, out, cfg, show_progress=False)
    train_progress(synthetic_dataset, out, replace(cfg, epochs=3), resume=True, show_progress=False)
    history = load_checkpoint(out).record["history"]
    state = torch.load(out.with_name("r.pt.resume"), weights_only=True)
    assert state["epoch"] == 3 and [h["epoch"] for h in state["history"]] == [1, 2, 3]
    assert [h["epoch"] for h in history] == [1, 2, 3]
    with pytest.raises(UserError, match="differs"):
        train_progress(synthetic_dataset, out, replace(cfg, epochs=4, lr=1e-4), resume=True, show_progress=False)
    with pytest.raises(UserError, match="no training state"):
        train_progress(synthetic_dataset, tmp_path / "fresh.pt", cfg, resume=True, show_progress=False)


def test_eval_cli_prints_metrics_and_rejects_bad_input(trained, synthetic_dataset, capsys):
    assert main(["eval-progress", "--data", str(synthetic_dataset), "--ckpt", str(trained.checkpoint)]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert {"mae", "completion_auroc", "false_completion_rate", "event_precision", "event_recall"} <= set(metrics)
    assert (
        main(
            [
                "eval-progress",
                "--data",
                str(synthetic_dataset),
                "--ckpt",
                str(trained.checkpoint),
                "--split",
                "everything",
            ]
        )
        == 2
    )
    assert main(["train-progress", "--data", str(synthetic_dataset), "--out", "/tmp/x.pt", "--encoder", "resnet"]) == 2
    assert "'resnet' is not one of 'cnn', 'mobilenet', 'siglip'" in capsys.readouterr().err
