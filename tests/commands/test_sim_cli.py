"""`harnesswam demos` and `harnesswam record` end to end on short episodes, and their bad-input errors."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cli_checks import default_signals, one_line_error, strict_json
from harnesswam.cli import main
from harnesswam.data.lerobot import LeRobotDataset, read_video
from harnesswam.envs.tabletop.rollout import motor_order
from harnesswam.envs.tabletop.tasks import get_task
from harnesswam.skills.capabilities import CapabilityProfile

SIZE = 32
TASK = "tabletop/sequence-refill-v0"


def _reference_prompts(task_id: str, seed: int) -> list[str]:
    plan = get_task(task_id).sample(np.random.default_rng(seed)).reference_plan
    profile = CapabilityProfile.scripted_tabletop()
    return [profile.render_prompt(n["op"], n["args"]) for n in motor_order(plan) if n["kind"] == "motor"]


@pytest.mark.slow
def test_demos_writes_a_readable_dataset_with_skill_segments(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "demos"
    code = main(
        [
            "demos",
            "--episodes",
            "2",
            "--out",
            str(out),
            "--tasks",
            f"{TASK},tabletop/counting-press-v0",
            "--seed",
            "3",
            "--no-failures",
            "--image-size",
            str(SIZE),
        ]
    )
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "wrote 2 episodes (2 complete" in captured.out
    assert "demos: 100%" in captured.err and "2/2" in captured.err, "a progress bar"
    assert out.stat().st_mode & 0o777 == 0o777 & ~_umask(), "the dataset root has a normal directory's mode"
    assert all(p.stat().st_mode & 0o777 == 0o666 & ~_umask() for p in out.rglob("*.mp4"))
    ds = LeRobotDataset(out)
    assert len(ds.episodes) == 2 and ds.fps == 20
    for i, (task_id, seed) in enumerate([(TASK, 3), ("tabletop/counting-press-v0", 4)]):
        meta = ds.episodes[i]
        assert meta.task == get_task(task_id).sample(np.random.default_rng(seed)).instruction
        assert [s.prompt for s in meta.segments] == _reference_prompts(task_id, seed)
        assert all(s.outcome == "success" for s in meta.segments)
        assert meta.segments[0].start == 0 and meta.segments[-1].end == meta.length - 1
        frames = ds.load_episode(i)
        assert frames.agent.shape == (meta.length, SIZE, SIZE, 3) and frames.wrist.shape == frames.agent.shape
        assert frames.agent.std() > 5, "rendered frames, not blanks"
        assert not np.array_equal(frames.agent[0], frames.agent[-1]), "the scene changes"
        assert np.all((frames.state[:, 7] >= -0.01) & (frames.state[:, 7] <= 1.01)), "gripper opening in [0, 1]"
        assert np.abs(np.diff(frames.state[:, :7], axis=0)).max() < 0.2, "joint states are a continuous trajectory"
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["total_frames"] == sum(e.length for e in ds.episodes)
    before = sorted((p, p.stat().st_mtime_ns) for p in out.rglob("*"))
    assert main(["demos", "--episodes", "1", "--out", str(out), "--image-size", str(SIZE)]) == 2
    one_line_error(capsys, f"{out} already exists and is not empty; pass --force to replace it")
    assert sorted((p, p.stat().st_mtime_ns) for p in out.rglob("*")) == before, "nothing rewritten"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@pytest.mark.slow
def test_record_writes_a_side_by_side_video(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "videos" / "refill.mp4"
    args = ["record", "--task", TASK, "--seed", "0", "--out", str(out), "--image-size", str(SIZE)]
    assert main(args) == 0
    captured = capsys.readouterr()
    printed = captured.out
    assert "record: " in captured.err and "frame/s" in captured.err, "a progress bar"
    assert out.stat().st_mode & 0o777 == 0o666 & ~_umask(), "a normal file's mode, not mkstemp's 0600"
    names = [st.name for st in get_task(TASK).sample(np.random.default_rng(0)).stages]
    assert f"stages: {len(names)}/{len(names)} met (" + ", ".join(f"{n} ✓" for n in names) + ")" in printed
    frames = read_video(out, 0, 10_000)
    assert len(frames) == int(printed.split(": ")[1].split()[0]) and frames[0].shape == (SIZE, 2 * SIZE, 3)
    assert list(out.parent.iterdir()) == [out], "no temporary file left behind"
    out.write_bytes(b"the user's own video")
    assert main(args) == 2
    one_line_error(capsys, f"{out} already exists; pass --force to replace it")
    assert out.read_bytes() == b"the user's own video"
    assert main([*args, "--force"]) == 0
    assert len(read_video(out, 0, 10_000)) == len(frames) and list(out.parent.iterdir()) == [out]


def test_unknown_task_exits_2_with_a_suggestion(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["record", "--task", "tabletop/sequence-refil-v0", "--out", str(tmp_path / "x.mp4")]) == 2
    assert "did you mean 'tabletop/sequence-refill-v0'" in capsys.readouterr().err
    assert main(["demos", "--episodes", "1", "--out", str(tmp_path / "d"), "--tasks", "tabletop/countng-bin-v0"]) == 2
    assert "tabletop/counting-bin-v0" in capsys.readouterr().err
    assert not (tmp_path / "d").exists() and not (tmp_path / "x.mp4").exists()


def test_existing_output_and_bad_options_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "full"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    assert main(["demos", "--episodes", "1", "--out", str(out)]) == 2
    assert "already exists and is not empty" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    assert main(["demos", "--episodes", "0", "--out", str(tmp_path / "a")]) == 2
    assert (
        main(["demos", "--episodes", "1", "--out", str(tmp_path / "b"), "--family", "transfer", "--tasks", TASK]) == 2
    )
    assert main(["demos", "--episodes", "1", "--out", str(tmp_path / "c"), "--family", "juggling"]) == 2
    assert main(["demos", "--episodes", "1", "--out", str(tmp_path / "d"), "--image-size", "15"]) == 2
    assert main(["record", "--task", TASK, "--out", str(tmp_path / "x.gif")]) == 2
    err = capsys.readouterr().err
    for words in ("1..1000000", "not both", "unknown task family", "even number", ".mp4"):
        assert words in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["full"]


def test_stages_line_names_each_stage_and_counts_the_met_ones() -> None:
    from harnesswam.commands.sim import stages_line

    line = stages_line((("open top drawer", True), ("cube on plate", False), ("drawers closed", True)))
    assert line == "stages: 2/3 met (open top drawer ✓, cube on plate ✗, drawers closed ✓)"


def test_output_paths_are_checked_before_any_work(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    (tmp_path / "f").write_text("a file, not a directory")
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main(["demos", "--episodes", "1", "--out", str(tmp_path / "f" / "ds")]) == 2
    one_line_error(capsys, "is not a directory", "f")
    assert main(["record", "--task", TASK, "--out", str(tmp_path / "f" / "x.mp4")]) == 2
    one_line_error(capsys, "is not a directory")
    assert main(["record", "--task", TASK, "--out", str(tmp_path / "f" / "deeper" / "x.mp4")]) == 2
    one_line_error(capsys, "is not a directory")
    assert main(["record", "--task", TASK, "--out", "/proc/x.mp4"]) == 2
    one_line_error(capsys, "cannot create files in /proc")
    assert main(["demos", "--episodes", "1", "--out", "/proc/harnesswam-ds"]) == 2
    one_line_error(capsys, "cannot create files in /proc")
    assert sorted(p.name for p in tmp_path.iterdir()) == before, "nothing written, no probe left"


@pytest.mark.parametrize("size", ["100000", "1026", "14", "17"])
def test_image_size_is_bounded(tmp_path: Path, capsys: pytest.CaptureFixture, size: str) -> None:
    assert main(["demos", "--episodes", "1", "--out", str(tmp_path / "ds"), "--image-size", size]) == 2
    one_line_error(capsys, "16..1024", size)
    assert main(["record", "--task", TASK, "--out", str(tmp_path / "x.mp4"), "--image-size", size]) == 2
    one_line_error(capsys, "16..1024")
    assert list(tmp_path.iterdir()) == []


def _terminate_when_temp_appears(
    args: list[str], workdir: Path, pattern: str, sig: int = signal.SIGTERM
) -> subprocess.CompletedProcess:
    """Start `python -m harnesswam.cli ARGS`, send `sig` once a temporary output matching `pattern` exists."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "harnesswam.cli", *args],
        cwd=workdir,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=os.environ | {"MUJOCO_GL": "egl"},
        preexec_fn=default_signals,
    )
    deadline = time.monotonic() + 60
    while not list(workdir.rglob(pattern)):
        assert proc.poll() is None, f"finished before it could be interrupted: {proc.communicate()}"
        assert time.monotonic() < deadline, "no temporary output appeared"
        time.sleep(0.05)
    time.sleep(1.0)  # well inside the episode: frames are being written
    assert proc.poll() is None, "finished before it could be interrupted"
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


@pytest.mark.slow
def test_sigterm_during_record_leaves_no_temporary_file(tmp_path: Path) -> None:
    args = ["record", "--task", "tabletop/occlusion-search-two-v0", "--out", "videos/y.mp4", "--image-size", "64"]
    done = _terminate_when_temp_appears(args, tmp_path, ".y.*.mp4")
    assert done.returncode == 143 and "Traceback" not in done.stderr, (done.returncode, done.stderr)
    assert list(tmp_path.rglob("*")) == [], "no temporary file, no half video, no directory created for it"


@pytest.mark.slow
def test_sigint_during_record_exits_130_and_leaves_no_temporary_file(tmp_path: Path) -> None:
    args = ["record", "--task", "tabletop/occlusion-search-two-v0", "--out", "videos/y.mp4", "--image-size", "64"]
    done = _terminate_when_temp_appears(args, tmp_path, ".y.*.mp4", signal.SIGINT)
    assert done.returncode == 130 and "Traceback" not in done.stderr, (done.returncode, done.stderr)
    assert list(tmp_path.rglob("*")) == []


@pytest.mark.slow
def test_sigterm_during_demos_leaves_no_partial_dataset(tmp_path: Path) -> None:
    args = [
        "demos",
        "--episodes",
        "3",
        "--out",
        "data/ds",
        "--image-size",
        "32",
        "--tasks",
        "tabletop/occlusion-search-v0",
    ]
    done = _terminate_when_temp_appears(args, tmp_path, ".ds.*.partial")
    assert done.returncode == 143 and "Traceback" not in done.stderr, (done.returncode, done.stderr)
    assert list(tmp_path.rglob("*")) == [], "no partial dataset left"


def test_tasks_lists_every_registered_task_with_family_k_budget_and_history(capsys: pytest.CaptureFixture) -> None:
    from harnesswam.envs.tabletop.tasks import TASKS

    assert main(["tasks", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["format"] == "harnesswam.tasks/v1" and doc["stats"] is False and doc["summary"] is None
    assert [r["id"] for r in doc["tasks"]] == list(TASKS)
    for row in doc["tasks"]:
        task = TASKS[row["id"]]
        stages = task.sample(np.random.default_rng(0)).stages
        assert (row["family"], row["budget"], row["k_min"], row["k_max"]) == (
            task.family,
            task.step_budget,
            len(stages),
            len(stages),
        )
        assert row["history_fraction"] == pytest.approx(sum(s.history for s in stages) / len(stages))
        assert "reference_steps" not in row, "the fast path runs no episode"
    assert main(["tasks", "--family", "counting"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["id", "family", "K", "budget", "history"]
    assert [ln.split()[0] for ln in lines[1:-1]] == [t.id for t in TASKS.values() if t.family == "counting"]
    assert main(["tasks", "--family", "juggling"]) == 2
    assert main(["tasks", "--stats", "--samples", "0"]) == 2
    assert "at least 1" in capsys.readouterr().err


def test_tasks_stats_measures_history_over_samples_and_the_budget_against_reference_episodes(
    capsys: pytest.CaptureFixture,
) -> None:
    from harnesswam.envs.tabletop.rollout import run_episode

    assert main(["tasks", "--tasks", TASK, "--stats", "--samples", "6", "--seeds", "2", "--json"]) == 0
    captured = capsys.readouterr()
    assert "tasks --stats: 100%" in captured.err, "a progress bar"
    doc = strict_json(captured.out)
    (row,) = doc["tasks"]
    insts = [get_task(TASK).sample(np.random.default_rng(s)) for s in range(6)]
    assert row["stages"] == sum(len(i.stages) for i in insts)
    assert row["history_stages"] == sum(st.history for i in insts for st in i.stages)
    steps = [run_episode(TASK, s).steps for s in range(2)]
    assert row["reference_steps"] == steps and row["reference_complete"] is True
    assert row["budget_ratio"] == pytest.approx(get_task(TASK).step_budget / max(steps))
    assert doc["summary"]["budget_ratio_min"] == doc["summary"]["budget_ratio_max"] == row["budget_ratio"]
    assert main(["tasks", "--tasks", TASK, "--stats", "--samples", "6", "--seeds", "2"]) == 0
    out = capsys.readouterr().out
    assert "over 6 samples of each of 1 tasks" in out and f"{row['budget_ratio']:.2f}x" in out


def test_negative_seed_is_aone_line_error(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["record", "--task", TASK, "--seed", "-1", "--out", str(tmp_path / "x.mp4")]) == 2
    one_line_error(capsys, "--seed must be a non-negative integer")
    assert main(["demos", "--episodes", "1", "--seed", "-3", "--out", str(tmp_path / "ds")]) == 2
    one_line_error(capsys, "--seed must be a non-negative integer")
    assert list(tmp_path.iterdir()) == []


def test_failure_scale_multiplies_every_default_rate_and_rejects_impossible_ones(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    from harnesswam.commands.sim import _failures
    from harnesswam.envs.tabletop.executor import FailureConfig

    base, scaled = FailureConfig(), _failures(True, 2.5)
    for kind in ("missed_grasp", "drop", "partial_open", "stall"):
        assert getattr(scaled, kind) == pytest.approx(2.5 * getattr(base, kind))
    assert scaled.enabled and not _failures(False, 2.5).enabled
    assert _failures(True, 0.0).draw("pick", np.random.default_rng(0)) is None
    for scale, words in (("9", "sum to"), ("-1", "non-negative"), ("nan", "non-negative"), ("inf", "non-negative")):
        assert main(["demos", "--episodes", "1", "--out", str(tmp_path / "d"), "--failure-scale", scale]) == 2
        one_line_error(capsys, "--failure-scale", words)
    for flags in (["--no-failures"], ["--failures"]):  # checked whatever the other flags say
        assert main(["demos", "--episodes", "1", "--out", str(tmp_path / "d"), *flags, "--failure-scale", "-5"]) == 2
        one_line_error(capsys, "--failure-scale must be a non-negative number, got -5.0")
    assert not (tmp_path / "d").exists()


def _demos(tmp_path: Path, *flags: str) -> list[str]:
    return ["demos", "--out", str(tmp_path / "ds"), "--tasks", TASK, "--image-size", str(SIZE), *flags]


@pytest.mark.parametrize(
    ("flags", "words"),
    [
        (["--episodes", "1e20"], "Invalid value for '--episodes'"),
        (["--episodes", "100000000000000000000"], "--episodes must be in 1..1000000, got 100000000000000000000"),
        (["--episodes", "1", "--seed", "9223372036854775808"], "--seed must be at most 9223372036854775807"),
        (["--episodes", "3", "--seed", "9223372036854775806"], "the last of 3 episodes uses seed + 2"),
        (["--episodes", "1", "--seed", "x"], "Invalid value for '--seed'"),
        (["--episodes", "1", "--image-size", "big"], "Invalid value for '--image-size'"),
        (["--episodes", "1", "--no-such-flag"], "No such option: --no-such-flag"),
        (["--episodes", "1", "--tasks", ""], "--tasks needs at least one task id, got ''"),
        (["--episodes", "1", "--tasks", " , "], "--tasks needs at least one task id"),
        (["--seed", "1"], "Missing option '--episodes'"),
    ],
)
def test_bad_demos_arguments_are_one_line_before_any_work(
    tmp_path: Path, capsys: pytest.CaptureFixture, flags: list[str], words: str
) -> None:
    args = _demos(tmp_path, *flags)
    if "--tasks" in flags:  # the case gives its own --tasks: drop the default one
        args.remove("--tasks")
        args.remove(TASK)
    assert main(args) == 2
    one_line_error(capsys, words)
    assert list(tmp_path.iterdir()) == [], "nothing written"


def test_demos_out_a_file_says_so_and_record_bounds_its_seed(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    (tmp_path / "taken").write_text("a file")
    assert main(["demos", "--episodes", "1", "--out", str(tmp_path / "taken")]) == 2
    one_line_error(capsys, "taken is a file; a dataset is a directory")
    assert main(["demos", "--episodes", "1", "--out", str(tmp_path / "taken"), "--force"]) == 2
    one_line_error(capsys, "is a file")
    assert (tmp_path / "taken").read_text() == "a file"
    assert main(["record", "--task", TASK, "--out", str(tmp_path / "x.mp4"), "--seed", str(2**63)]) == 2
    one_line_error(capsys, "--seed must be at most")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken"]
