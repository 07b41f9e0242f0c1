"""Training, resuming and evaluating on a synthetic LeRobot v3 dataset written by the project's writer."""

import json
import os
from dataclasses import replace

import pytest

torch = pytest.importorskip("torch")

from harnesswam.cli import main  # noqa: E402
from harnesswam.errors import UserError  # noqa: E402
from harnesswam.progress.checkpoint import load_checkpoint  # noqa: E402
from harnesswam.progress.encoders import EncoderKind  # noqa: E402
from harnesswam.progress.evaluate import evaluate_checkpoint  # noqa: E402
from harnesswam.progress.model import ProgressModelConfig  # noqa: E402
from harnesswam.progress.text import TextKind  # noqa: E402
from harnesswam.progress.train import TrainConfig, train_progress  # noqa: E402

SMALL = TrainConfig(
    encoder=EncoderKind.CNN,
    text=TextKind.LEARNED,
    image_size=32,
    epochs=12,
    groups=8,
    group_size=4,
    lr=3e-3,
    val_fraction=0.25,
    test_fraction=0.25,
    model=ProgressModelConfig(d_model=32, n_heads=2, dropout=0.0),
)


@pytest.fixture(scope="module")
def trained(synthetic_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("ckpt") / "progress.pt"
    return train_progress(synthetic_dataset, out, SMALL, show_progress=False)


def test_training_learns_progress_and_stores_its_records(trained, synthetic_dataset):
    ckpt = load_checkpoint(trained.checkpoint)
    rec = ckpt.record
    assert set(rec["split"]) == {"train", "val", "test"} and len(rec["split"]["test"]) == 2
    assert not set(rec["split"]["train"]) & set(rec["split"]["test"] + rec["split"]["val"])
    assert ckpt.model.config.vocab == ("open the top drawer", "pick up the red cube")
    history = rec["history"]
    assert len(history) == SMALL.epochs
    assert rec["metrics"]["val"]["mae"] == min(h["mae"] for h in history)  # best-by-validation selection
    assert history[-1]["mae"] < history[0]["mae"]
    test = evaluate_checkpoint(synthetic_dataset, trained.checkpoint, split="test")
    assert test.mae < 0.15 and test.n_success >= 3 and test.n_failed >= 0
    umask = os.umask(0)
    os.umask(umask)
    assert trained.checkpoint.stat().st_mode & 0o777 == 0o666 & ~umask, "a normal file, not mkstemp's 0600"


def test_resume_continues_the_saved_run(synthetic_dataset, tmp_path):
    out = tmp_path / "r.pt"
    cfg = replace(SMALL, epochs=2)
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
