"""`harnesswam eval --reasoner vlm`: the Task Manager of every episode asks a real (stdlib) OpenAI-compatible HTTP
server (`tests/vlm_fake.py`), the manifest records the model and the server but never the key, and a method that
would not use the reasoner is refused before anything is written."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cli_checks import one_line_error
from harnesswam.cli import main
from vlm_fake import VLM_KEY, VLM_KEY_ENV, VLM_MODEL

TASK = "tabletop/sequence-refill-v0"  # the scene the fake server describes (seed 10000)


def test_eval_with_the_vlm_reasoner_asks_the_server_in_every_episode(
    tmp_path: Path, vlm_server: tuple[str, list], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("openai", reason="the VLM reasoner needs the 'vlm' extra: pip install 'harnesswam[vlm]'")
    base_url, requests = vlm_server
    monkeypatch.setenv(VLM_KEY_ENV, VLM_KEY)
    out = tmp_path / "eval"
    args = ["eval", "--tasks", TASK, "--rollouts", "1", "--methods", "harnesswam", "--image-size", "64",
            "--reasoner", "vlm", "--vlm-base-url", base_url, "--vlm-model", VLM_MODEL, "--vlm-api-key-env",
            VLM_KEY_ENV, "--vlm-max-retries", "0", "--out", str(out)]  # fmt: skip
    assert main(args) == 0, capsys.readouterr().err
    (line,) = (out / "results.jsonl").read_text(encoding="utf-8").splitlines()
    result = json.loads(line)
    assert result["method"] == "harnesswam" and result["seed"] == 10000 and result["manager_calls"] >= 2
    records = [json.loads(x) for x in Path(result["trace"]).read_text(encoding="utf-8").splitlines()]
    calls = [r["call"] for r in records if r["kind"] == "call"]
    assert len(calls) == result["manager_calls"] and {c["reasoner"] for c in calls} == {f"vlm:{VLM_MODEL}"}
    assert [c["kind"] for c in calls[:2]] == ["perceive", "plan"]
    (plan,) = [r["plan"] for r in records if r["kind"] == "plan"][:1]
    assert [n["op"] for n in plan["nodes"]] == ["move", "put"]  # the server's plan, not the embedded parser's
    assert len(requests) == sum(c["attempts"] for c in calls)
    assert all(auth == f"Bearer {VLM_KEY}" and body["model"] == VLM_MODEL for auth, body in requests)
    episode = json.loads((out / "evaluation.json").read_text(encoding="utf-8"))["config"]["episode"]
    assert episode["reasoner"] == "vlm" and episode["vlm"]["model"] == VLM_MODEL
    assert episode["vlm"]["base_url"] == base_url
    for path in (out / "evaluation.json", out / "results.jsonl", Path(result["trace"])):
        assert VLM_KEY not in path.read_text(encoding="utf-8"), path


@pytest.mark.parametrize(
    ("methods", "words"),
    [
        ("harnesswam,whole-task", "WAM + Whole Task asks no Task Manager: drop --reasoner vlm (or leave whole-task"),
        ("oracle-upper-bound", "has its own privileged reasoner: drop --reasoner vlm (or leave oracle-upper-bound"),
    ],
)
def test_a_method_that_asks_no_vlm_is_refused_before_anything_is_written(
    tmp_path: Path, methods: str, words: str, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["eval", "--tasks", TASK, "--rollouts", "1", "--methods", methods, "--reasoner", "vlm",
            "--vlm-base-url", "http://127.0.0.1:9/v1", "--vlm-model", "m", "--out", str(tmp_path / "eval")]  # fmt: skip
    assert main(args) == 2
    one_line_error(capsys, words)
    assert not (tmp_path / "eval").exists()
