"""`eval.episodes.run_one`: one real episode from a picklable spec, the same conditions under every method."""

from __future__ import annotations

import pickle

import pytest

from harnesswam.errors import UserError
from harnesswam.eval.episodes import EpisodeOptions, EpisodeSpec, failure_config, run_one, specs
from harnesswam.manager.reasoners.base import ORACLE_LABEL, ORACLE_METHOD
from harnesswam.runtime.trace import read_trace
from harnesswam.types import ExitStatus


def test_specs_are_matched_across_methods_and_ablations_and_checked() -> None:
    out = specs(["t/a-v0", "t/b-v0"], [7, 8], ["harnesswam", "static-plan"], ["wo-recovery"])
    assert len(out) == 12 and out[0] == EpisodeSpec("t/a-v0", 7, "harnesswam")
    by_condition = {}
    for s in out:
        by_condition.setdefault((s.method, s.ablation), set()).add((s.task, s.seed))
    assert len({frozenset(v) for v in by_condition.values()}) == 1  # every condition gets the same episodes
    assert pickle.loads(pickle.dumps(out[0])) == out[0]
    with pytest.raises(UserError, match="unknown method 'oracle'"):
        EpisodeSpec("t/a-v0", 1, "oracle")
    with pytest.raises(UserError, match="unknown ablation"):
        EpisodeSpec("t/a-v0", 1, "harnesswam", "wo-memory")
    with pytest.raises(UserError, match="seed must be an integer"):
        EpisodeSpec("t/a-v0", -1)
    with pytest.raises(UserError, match="needs a server"):
        EpisodeOptions(reasoner="vlm")
    with pytest.raises(UserError, match="non-negative"):
        failure_config(EpisodeOptions(failure_scale=-1.0))
    assert not failure_config(EpisodeOptions(failures=False)).enabled
    assert failure_config(EpisodeOptions(failure_scale=2.0)).missed_grasp == 0.2


def test_whole_task_episode_writes_its_trace_and_result(tmp_path) -> None:
    options = EpisodeOptions(image_size=64, trace_dir=tmp_path, keyframe_size=0)
    result = run_one(EpisodeSpec("tabletop/sequence-refill-v0", 3, "whole-task"), options)
    assert result.status is ExitStatus.BUDGET and result.method == "whole-task" and result.manager_calls == 0
    records = read_trace(result.trace)
    assert records[-1]["kind"] == "result" and records[-1]["result"] == result.to_json()


def test_the_oracle_episode_is_labelled_an_upper_bound_in_its_trace(tmp_path) -> None:
    options = EpisodeOptions(trace_dir=tmp_path, failures=False)  # 256 px: what the estimator is trained at
    result = run_one(EpisodeSpec("tabletop/transfer-bin-v0", 3, ORACLE_METHOD), options)
    assert result.status is ExitStatus.SUCCESS and all(result.stages.values()), result.reason
    calls = [r["call"] for r in read_trace(result.trace) if r["kind"] == "call"]
    assert calls and {c["reasoner"] for c in calls} == {ORACLE_LABEL}
    assert ORACLE_METHOD in result.trace
