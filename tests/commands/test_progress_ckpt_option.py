"""`--progress-ckpt` on `run` and `eval`: the episode runs the given checkpoint, the evaluation manifest records it
(path and content hash) and its training seeds are the ones refused, and a bad checkpoint is one line before any
work."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
import torch

from cli_checks import one_line_error
from harnesswam.cli import main
from harnesswam.progress.checkpoint import SHIPPED

TASK = "tabletop/sequence-refill-v0"  # the shortest task


def _variant(tmp_path: Path, name: str, **dataset: object) -> Path:
    """A copy of the shipped checkpoint with some of its `dataset` record replaced."""
    data = torch.load(SHIPPED, map_location="cpu", weights_only=True)
    data["dataset"].update(dataset)
    out = tmp_path / name
    torch.save(data, out)
    return out


def test_bad_progress_checkpoints_are_one_line_and_nothing_is_written(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    garbage = tmp_path / "ckpt" / "random.pt"
    garbage.parent.mkdir()
    garbage.write_bytes(b"\x00\x01 not a checkpoint" * 40)
    old = _variant(tmp_path / "ckpt", "v1.pt", render_version=1)  # trained on render version 1, never validated on 2
    seen = _variant(tmp_path / "ckpt", "seen.pt", seeds=list(range(10_000, 10_050)))
    cases = [
        (tmp_path / "ckpt" / "missing.pt", "progress checkpoint not found"),
        (garbage, "not a HarnessWAM checkpoint"),
        (old, "knows render version(s) 1, the tabletop suite renders version 2"),
    ]
    for command in (["run", "--task", TASK, "--seed", "10000"], ["eval", "--tasks", TASK, "--rollouts", "1"]):
        for ckpt, words in cases:
            assert main([*command, "--progress-ckpt", str(ckpt), "--out", str(tmp_path / "out")]) == 2, (command, ckpt)
            one_line_error(capsys, words)
    # eval refuses the seeds the given checkpoint was trained on (the shipped one's are 2000-2099)
    assert main(["eval", "--tasks", TASK, "--rollouts", "1", "--progress-ckpt", str(seen), "--out",
                 str(tmp_path / "out")]) == 2  # fmt: skip
    one_line_error(capsys, "(10000; it used 10000-10049)")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt"]


@pytest.mark.slow
def test_eval_runs_the_given_checkpoint_and_its_manifest_records_it(tmp_path: Path, capsys) -> None:
    data = torch.load(SHIPPED, map_location="cpu", weights_only=True)
    data["state_dict"] = {k: torch.zeros_like(v) for k, v in data["state_dict"].items()}  # one constant estimate
    blank = tmp_path / "blank.pt"
    torch.save(data, blank)
    out = tmp_path / "eval"
    args = ["eval", "--tasks", TASK, "--rollouts", "1", "--methods", "harnesswam", "--failures", "off"]
    assert main([*args, "--progress-ckpt", str(blank), "--out", str(out)]) == 0
    capsys.readouterr()
    config = json.loads((out / "evaluation.json").read_text())["config"]
    assert config["progress_checkpoint"]["path"] == str(blank.resolve())
    assert config["progress_checkpoint"]["sha256"] == hashlib.sha256(blank.read_bytes()).hexdigest()
    assert config["progress_checkpoint"]["training_seeds"] == list(range(2000, 2100))
    assert config["episode"]["progress_checkpoint"] == str(blank.resolve())
    (trace,) = (out / "traces").iterdir()
    records = [json.loads(line) for line in trace.read_text().splitlines()]
    estimates = {v for r in records if r["kind"] == "progress" for v in zip(r["p"], r["c"], strict=True)}
    assert len(estimates) == 1, "every step's estimate comes from the zeroed model, so they are all one value"
    # resuming with the shipped checkpoint instead is another evaluation: refused, naming the field
    assert main([*args, "--out", str(out), "--resume"]) == 2
    one_line_error(capsys, "progress_checkpoint =", "this run has null")
