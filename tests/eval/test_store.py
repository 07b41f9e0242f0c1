"""The results log survives SIGKILL at any moment: a resumed run loses and duplicates nothing (real processes)."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from harnesswam.errors import UserError
from harnesswam.eval.store import ResultsLog, key_of
from harnesswam.types import EpisodeResult, ExitStatus

TASKS = ("tabletop/a-v0", "tabletop/b-v0")
SEEDS = range(60)


def _result(task: str, seed: int) -> EpisodeResult:
    return EpisodeResult(task, seed, "harnesswam", "", ExitStatus.SUCCESS, "x" * 2000, {"s": True}, 1, 0.1, 1, 0, 0)


# A resumable writer: skips what the log holds, appends the rest one by one (the shape of the evaluation runner).
WRITER = f"""
import sys
from harnesswam.eval.store import ResultsLog
from harnesswam.types import EpisodeResult, ExitStatus
log = ResultsLog(sys.argv[1])
done = log.done()
for task in {TASKS!r}:
    for seed in range({SEEDS.stop}):
        if (task, seed, "harnesswam", "") in done:
            continue
        log.append(EpisodeResult(task, seed, "harnesswam", "", ExitStatus.SUCCESS, "x" * 2000, {{"s": True}}, 1, 0.1,
                                 1, 0, 0))
log.close()
"""


def test_sigkill_at_random_moments_then_resume_loses_and_duplicates_nothing(tmp_path: Path) -> None:
    """Each writer is killed once the log has grown by a random share of its final size (so the kills land
    mid-run however fast this machine is); the next one resumes. At the end every episode is there once."""
    path = tmp_path / "results.jsonl"
    rng = random.Random(7)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[2] / "src")}
    line = len(json.dumps(_result(TASKS[0], 0).to_json(), separators=(",", ":"))) + 1
    final = line * len(TASKS) * len(SEEDS)
    kills = 0
    for _ in range(60):
        size = path.stat().st_size if path.exists() else 0
        target = size + rng.uniform(0.02, 0.25) * final
        proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], env=env)
        while proc.poll() is None and (path.stat().st_size if path.exists() else 0) < target:
            time.sleep(0.0005)
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            kills += 1
        proc.wait()
        if proc.returncode == 0:
            break
    else:
        pytest.fail("the writer never finished")
    assert kills >= 3, "the writer was not killed often enough to test anything"
    keys = [key_of(r) for r in ResultsLog(path).read()]
    assert len(keys) == len(set(keys)) == len(TASKS) * len(SEEDS)
    assert path.read_bytes().endswith(b"\n")


def test_a_torn_last_line_is_ignored_when_read_and_cut_when_appending(tmp_path: Path) -> None:
    path = tmp_path / "results.jsonl"
    with ResultsLog(path) as log:
        log.append(_result(TASKS[0], 0))
    whole = path.read_bytes()
    path.write_bytes(whole + json.dumps(_result(TASKS[0], 1).to_json()).encode()[:100])  # killed mid-write
    assert [key_of(r) for r in ResultsLog(path).read()] == [(TASKS[0], 0, "harnesswam", "")]
    with ResultsLog(path) as log:
        log.append(_result(TASKS[0], 1))
    assert [r.seed for r in ResultsLog(path).read()] == [0, 1]


def test_a_recorded_episode_is_refused_and_a_corrupt_line_named(tmp_path: Path) -> None:
    path = tmp_path / "results.jsonl"
    with ResultsLog(path) as log:
        log.append(_result(TASKS[0], 0))
        with pytest.raises(UserError, match="an episode is recorded once"):
            log.append(_result(TASKS[0], 0))
    path.write_bytes(path.read_bytes() + b"{not json}\n")
    with pytest.raises(UserError, match=r"results.jsonl:2: not a JSON object"):
        ResultsLog(path).read()
