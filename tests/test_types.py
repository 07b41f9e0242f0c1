"""The episode's exit record and the exceptions that end an episode."""

from __future__ import annotations

import json

import pytest

from harnesswam.errors import HarnessError, UserError
from harnesswam.types import BudgetExhausted, EpisodeEnd, EpisodeError, EpisodeResult, ExitStatus, Terminated


def result(**kw) -> EpisodeResult:
    fields = {
        "task": "tabletop/occlusion-drawer-v0",
        "seed": 7001,
        "method": "harnesswam",
        "ablation": "",
        "status": "failure",
        "reason": "terminated: cube not found",
        "stages": {"drawer_open": True, "cube_grasped": True, "cube_on_plate": False},
        "steps": 412,
        "wall_time": 12.5,
        "manager_calls": 9,
        "recoveries": 1,
        "replans": 2,
        "trace": "runs/x/trace.jsonl",
    }
    return EpisodeResult(**(fields | kw))


def test_episode_result_derives_sr_sub_and_round_trips():
    r = result()
    assert r.status is ExitStatus.FAILURE and not r.success
    assert r.sr_sub == pytest.approx(2 / 3)
    data = json.loads(json.dumps(r.to_json()))
    assert data["format"] == "harnesswam.episode/v1" and data["sr_sub"] == pytest.approx(2 / 3)
    assert list(data["stages"]) == ["drawer_open", "cube_grasped", "cube_on_plate"]  # stage order kept
    assert EpisodeResult.from_json(data) == r
    assert result(stages={}).sr_sub == 1.0 and result(status="success", trace=None).success
    with pytest.raises(TypeError):
        r.stages["cube_on_plate"] = True  # read-only


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"status": "crashed"}, "status must be one of"),
        ({"stages": {"a": 1}}, "stages must map stage names to booleans"),
        ({"steps": -1}, "steps must be a non-negative int"),
        ({"replans": 1.0}, "replans must be a non-negative int"),
        ({"seed": "7"}, "seed must be a int"),
        ({"wall_time": float("nan")}, "wall_time must be a finite number"),
        ({"task": None}, "task must be a string"),
        ({"trace": 3}, "trace must be a path string or null"),
    ],
)
def test_episode_result_refuses_bad_fields(change, message):
    with pytest.raises(UserError, match=message):
        result(**change)


def test_episode_result_json_is_checked():
    data = result().to_json()
    with pytest.raises(UserError, match=r"sr_sub 1\.0 disagrees with its stages"):
        EpisodeResult.from_json({**data, "sr_sub": 1.0})
    with pytest.raises(UserError, match="expected an object with keys"):
        EpisodeResult.from_json({k: v for k, v in data.items() if k != "replans"})
    with pytest.raises(UserError, match="format must be"):
        EpisodeResult.from_json({**data, "format": "harnesswam.episode/v0"})


@pytest.mark.parametrize(
    ("cls", "status"),
    [(Terminated, ExitStatus.FAILURE), (BudgetExhausted, ExitStatus.BUDGET), (EpisodeError, ExitStatus.ERROR)],
)
def test_each_way_out_carries_its_reason_and_maps_to_one_status(cls, status):
    with pytest.raises(EpisodeEnd) as info:
        raise cls("why it ended")
    assert info.value.status is status and info.value.reason == "why it ended" and str(info.value) == "why it ended"
    assert isinstance(info.value, HarnessError) and not isinstance(info.value, UserError)
    assert len({Terminated.status, BudgetExhausted.status, EpisodeError.status}) == 3


def test_the_records_import_no_numpy():
    import subprocess
    import sys

    code = "import json, sys; import harnesswam.types; print(json.dumps('numpy' in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60)
    assert json.loads(out.stdout) is False


def test_labels_and_metrics_round_trip_and_old_records_still_read() -> None:
    labelled = result(labels=("oracle-perception",), metrics={"sr_rc": 0.5})
    data = labelled.to_json()
    assert data["labels"] == ["oracle-perception"] and data["metrics"] == {"sr_rc": 0.5}
    assert EpisodeResult.from_json(data) == labelled
    plain = result().to_json()
    assert "labels" not in plain and "metrics" not in plain  # the tabletop suite's records are unchanged
    assert EpisodeResult.from_json(plain).labels == ()


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("labels", "oracle", "labels must be a list of non-empty strings"),
        ("labels", ("",), "labels must be a list of non-empty strings"),
        ("metrics", {"sr_rc": float("nan")}, "metrics must map names to finite numbers"),
        ("metrics", {"sr_rc": True}, "metrics must map names to finite numbers"),
    ],
)
def test_bad_labels_or_metrics_name_what_is_wrong(field, value, message) -> None:
    with pytest.raises(UserError, match=message):
        result(**{field: value})
