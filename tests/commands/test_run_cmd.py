"""`harnesswam run` and `harnesswam report` end to end on the shortest task, and their bad-input errors."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cli_checks import default_signals, one_line_error
from harnesswam.cli import main
from harnesswam.runtime.trace import read_trace
from harnesswam.viz.report import episode_html

TASK = "tabletop/sequence-refill-v0"  # the shortest task (about 340 control steps)
ARGS = ["run", "--task", TASK, "--seed", "0", "--image-size", "128", "--failures", "off"]
TRACE = "tabletop__sequence-refill-v0__s0__harnesswam.trace.jsonl"


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = os.environ | {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    return subprocess.run(
        [sys.executable, "-m", "harnesswam.cli", *args], cwd=cwd, capture_output=True, text=True, env=env, timeout=1200
    )


@pytest.mark.slow
def test_run_writes_the_trace_a_video_and_the_report_and_report_rebuilds_the_same_bytes(tmp_path: Path) -> None:
    import imageio.v2 as imageio

    done = _cli(*ARGS, "--out", "out", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    out = tmp_path / "out"
    assert sorted(p.name for p in out.iterdir()) == sorted([TRACE, "episode.mp4", "report.html"]), "no temporary file"
    lines = done.stdout.splitlines()
    assert lines[0].startswith("success: stages 2/2 (SR_task 1, SR_sub 1.00), ") and "[harnesswam]" in lines[0]
    assert lines[1:] == [f"trace: out/{TRACE}", lines[2], "report: out/report.html"]
    records = read_trace(out / TRACE)
    result = records[-1]["result"]
    assert f"{result['steps']} steps, {result['manager_calls']} Task Manager calls" in lines[0]
    assert "run: step 0: start " in done.stderr and "Traceback" not in done.stderr, "plain lines when not a terminal"
    reader = imageio.get_reader(out / "episode.mp4")
    frames = sum(1 for _ in reader)
    reader.close()
    assert frames == result["steps"] + 1 and lines[2] == f"video: out/episode.mp4 ({frames} frames at 20 fps)"
    html = (out / "report.html").read_bytes()
    assert html == episode_html(records).encode()
    rebuilt = _cli("report", f"out/{TRACE}", "--out", "again.html", cwd=tmp_path)
    assert rebuilt.returncode == 0, rebuilt.stderr
    assert (tmp_path / "again.html").read_bytes() == html, "the same trace gives the same bytes"
    assert rebuilt.stdout.startswith("wrote again.html: ")
    refused = _cli("report", f"out/{TRACE}", cwd=tmp_path)  # the default, report.html beside the trace, exists
    assert refused.returncode == 2 and refused.stderr.strip().splitlines() == [
        "harnesswam: error: out/report.html already exists; pass --force to replace it"
    ]
    assert (out / "report.html").read_bytes() == html


def test_run_refuses_a_non_empty_out_dir_without_force(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main([*ARGS, "--out", str(out)]) == 2
    one_line_error(capsys, f"{out} already exists and is not empty; pass --force to replace it")
    assert [p.name for p in out.iterdir()] == ["notes.txt"]
    (tmp_path / "file").write_text("a file")
    assert main([*ARGS, "--out", str(tmp_path / "file")]) == 2
    one_line_error(capsys, "is a file")


@pytest.mark.parametrize(
    ("flags", "words"),
    [
        (["--method", "static-plan", "--ablation", "wo-recovery"], "apply to harnesswam, not to the static-plan"),
        (["--method", "whole-task", "--ablation", "progress-only"], "not to the whole-task baseline"),
        (["--method", "oracle"], "Invalid value for '--method'"),
        (
            [
                "--method",
                "oracle-upper-bound",
                "--reasoner",
                "vlm",
                "--vlm-base-url",
                "http://127.0.0.1:9/v1",
                "--vlm-model",
                "m",
            ],
            "has its own privileged reasoner: drop --reasoner vlm",
        ),
        (["--method", "planner"], "Invalid value for '--method'"),
        (["--ablation", "wo-memory"], "Invalid value for '--ablation'"),
        (["--failures", "-1"], "--failures must be default, off or a non-negative number, got '-1'"),
        (["--failures", "often"], "--failures must be default, off or a non-negative number"),
        (["--failures", "9"], "--failures 9.0: "),
        (["--reasoner", "vlm"], "--reasoner vlm needs --vlm-base-url and --vlm-model"),
        (["--vlm-base-url", "http://127.0.0.1:9/v1"], "are for --reasoner vlm"),
        (["--reasoner", "vlm", "--vlm-base-url", "ftp://x", "--vlm-model", "m"], "base_url must start with http"),
        (["--image-size", "15"], "even number of pixels"),
    ],
)
def test_bad_run_arguments_are_one_line_and_nothing_is_written(
    tmp_path: Path, capsys: pytest.CaptureFixture, flags: list[str], words: str
) -> None:
    assert main([*ARGS, *flags, "--out", str(tmp_path / "out")]) == 2
    one_line_error(capsys, words)
    assert list(tmp_path.iterdir()) == []


def _closed_port() -> int:
    import socket

    with socket.socket() as sock:  # nothing listens on it once closed
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


WAM_COMMANDS = {
    "run": ["run", "--task", TASK, "--seed", "0"],
    "eval": ["eval", "--tasks", TASK, "--rollouts", "1", "--methods", "harnesswam"],
}


@pytest.mark.parametrize("command", sorted(WAM_COMMANDS))
@pytest.mark.parametrize(
    ("flags", "words"),
    [
        (["--wam", "http://127.0.0.1:8000"], "--wam must be scripted or a ws://HOST:PORT"),
        (["--wam", "lingbot"], "--wam must be scripted or a ws://HOST:PORT (or wss://) server url, got 'lingbot'"),
        (["--wam", "ws://127.0.0.1:70000"], "--wam: bad WAM server url 'ws://127.0.0.1:70000': Port out of range"),
        (["--wam", "ws://127.0.0.1:0"], "port 0"),
        (["--wam", "ws://:8000"], "names a host"),
        (["--wam", "ws://me:hunter2@127.0.0.1:8000"], "must not carry credentials"),
        (["--wam", "ws://127.0.0.1:8000", "--wam-protocol", "grpc"], "unknown WAM protocol 'grpc'; choose one of"),
        (["--wam", "ws://127.0.0.1:8000", "--wam-keys", "libero"], "unknown WAM key preset 'libero'"),
        (["--wam", "ws://127.0.0.1:8000", "--wam-timeout", "0"], "timeout must be a positive number of seconds"),
        (["--wam", "ws://127.0.0.1:8000", "--failures", "off"], "a served executor takes them from"),
        (["--wam-keys", "harnesswam"], "--wam-keys is for --wam ws://HOST:PORT"),
        (["--wam-protocol", "lingbot-va", "--wam-timeout", "5"], "--wam-protocol, --wam-timeout are for --wam ws://"),
        (["--wam", "ws://127.0.0.1:{closed}"], "cannot reach the WAM server at ws://127.0.0.1:{closed} after 5"),
        (
            ["--wam", "ws://127.0.0.1:8000", "--wam-protocol", "vla-eval", "--wam-keys", "openpi-libero"],
            "--wam: the vla-eval protocol takes no 'openpi-libero'; choose one of vla-eval, harnesswam",
        ),
        (["--wam", "ws://127.0.0.1:8000", "--wam-keys", "vla-eval"], "the openpi protocol takes no 'vla-eval'"),
        (["--wam-protocol", "vla-eval"], "--wam-protocol is for --wam ws://HOST:PORT"),
        (
            ["--wam", "ws://127.0.0.1:{closed}", "--wam-protocol", "vla-eval"],
            "cannot reach the vla-eval server at ws://127.0.0.1:{closed} after 5",
        ),
    ],
)
def test_bad_wam_options_are_one_line_before_any_work(
    tmp_path: Path, capsys: pytest.CaptureFixture, command: str, flags: list[str], words: str
) -> None:
    closed = _closed_port()
    flags = [f.format(closed=closed) for f in flags]
    assert main([*WAM_COMMANDS[command], *flags, "--out", str(tmp_path / "out")]) == 2
    line = one_line_error(capsys, words.format(closed=closed))
    assert "hunter2" not in line, "no secret in an error line"
    assert list(tmp_path.iterdir()) == [], "no manifest, no trace"


def test_unknown_task_and_bad_seed_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["run", "--task", "tabletop/sequence-refil-v0", "--seed", "0", "--out", str(tmp_path / "o")]) == 2
    one_line_error(capsys, "did you mean 'tabletop/sequence-refill-v0'")
    assert main(["run", "--task", TASK, "--seed", "-2", "--out", str(tmp_path / "o")]) == 2
    one_line_error(capsys, "--seed must be a non-negative integer")
    assert list(tmp_path.iterdir()) == []


def test_report_of_a_missing_or_malformed_trace_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["report", str(tmp_path / "none.jsonl")]) == 2
    one_line_error(capsys, "none.jsonl: cannot read the trace")
    (tmp_path / "bad.jsonl").write_text('{"kind": "episode_start", "step": 0, "t": 0}\n{oops\n')
    assert main(["report", str(tmp_path / "bad.jsonl"), "--out", str(tmp_path / "r.html")]) == 2
    one_line_error(capsys, "bad.jsonl:2: not a JSON object")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.jsonl"]


def test_the_run_choices_are_the_runtimes_methods_and_ablations() -> None:
    from harnesswam.commands.run import Ablation, Method
    from harnesswam.runtime.baselines import METHODS
    from harnesswam.runtime.config import ABLATIONS

    assert tuple(m.value for m in Method) == METHODS
    assert tuple(a.value for a in Ablation) == tuple(ABLATIONS)


def test_the_wam_option_defaults_are_the_clients() -> None:
    from harnesswam.commands._wam_options import DEFAULT_PROTOCOL, DEFAULT_WAM_TIMEOUT_S, wam_option
    from harnesswam.wam.websocket import DEFAULT_TIMEOUT, DIALECTS, RemoteWAM

    assert DEFAULT_WAM_TIMEOUT_S == DEFAULT_TIMEOUT and DIALECTS[0] == DEFAULT_PROTOCOL
    assert wam_option("scripted") is None
    remote = wam_option("ws://127.0.0.1:8000", "lingbot-va", check=False)
    assert remote == RemoteWAM("ws://127.0.0.1:8000", "lingbot-va", "lingbot-libero", 30.0)
    assert wam_option("wss://gpu:9", check=False).keys == "openpi-libero"
    assert wam_option("ws://127.0.0.1:8000", "vla-eval", check=False).keys == "vla-eval"


@pytest.mark.slow
def test_ctrl_c_during_run_leaves_a_complete_trace_and_no_video_or_report(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "harnesswam.cli", *ARGS, "--out", "out"],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=os.environ | {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")},
        preexec_fn=default_signals,
    )
    deadline = time.monotonic() + 600
    trace = tmp_path / "out" / TRACE
    while not (trace.exists() and '"kind":"progress"' in trace.read_text()):
        assert proc.poll() is None, f"finished before it could be interrupted: {proc.communicate()}"
        assert time.monotonic() < deadline, "the episode did not start"
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "Traceback" not in err, (proc.returncode, err)
    assert [p.name for p in (tmp_path / "out").iterdir()] == [TRACE], "no partial video, no report, no temporary file"
    records = read_trace(trace)
    kinds = [r["kind"] for r in records]
    assert kinds[-2:] == ["episode_end", "result"] and kinds.count("result") == 1
    assert records[-1]["result"]["reason"].startswith("the episode was stopped (KeyboardInterrupt")
