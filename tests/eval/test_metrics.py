"""SR_task and SR_sub with Wilson intervals (`eval/metrics.py`), checked against hand-computed values."""

from __future__ import annotations

import math

import pytest

from harnesswam.eval.metrics import Rate, Summary, by_family, wilson
from harnesswam.types import EpisodeResult, ExitStatus


def _result(task: str, stages: list[bool], method: str = "harnesswam", ablation: str = "", calls: int = 4):
    return EpisodeResult(
        task=task,
        seed=0,
        method=method,
        ablation=ablation,
        status=ExitStatus.SUCCESS if all(stages) else ExitStatus.FAILURE,
        reason="",
        stages={f"s{i}": v for i, v in enumerate(stages)},
        steps=100,
        wall_time=2.0,
        manager_calls=calls,
        recoveries=0,
        replans=1,
    )


def test_wilson_matches_the_textbook_values() -> None:
    lo, hi = wilson(8, 10)  # the standard example: 0.8 over 10 trials
    assert math.isclose(lo, 0.4902, abs_tol=1e-4) and math.isclose(hi, 0.9433, abs_tol=1e-4)
    assert wilson(0, 20)[0] == 0.0 and math.isclose(wilson(0, 20)[1], 0.1611, abs_tol=1e-4)
    assert wilson(20, 20)[1] == 1.0
    assert wilson(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError, match="0 <= successes <= n"):
        wilson(3, 2)


def test_sr_task_counts_episodes_with_every_stage_and_sr_sub_macro_averages_the_fractions() -> None:
    results = [
        _result("t/a", [True, True, True]),  # 1 and 1
        _result("t/a", [True, False, False]),  # 0 and 1/3
        _result("t/b", [True, False]),  # 0 and 1/2
        _result("t/b", [False, False, False, False]),  # 0 and 0
    ]
    s = Summary.of(results)
    assert s.sr_task.value == 0.25 and s.sr_task.n == 4
    assert math.isclose(s.sr_sub.value, (1 + 1 / 3 + 1 / 2 + 0) / 4)
    assert (s.sr_task.low, s.sr_task.high) == wilson(1, 4)
    assert (s.sr_sub.low, s.sr_sub.high) == wilson((1 + 1 / 3 + 1 / 2), 4)
    assert s.manager_calls == 4 and s.steps == 100 and s.wall_time == 2.0 and s.replans == 1


def test_no_episodes_gives_an_undefined_rate_not_a_zero() -> None:
    s = Summary.of([])
    assert s.sr_task.value is None and (s.sr_task.low, s.sr_task.high) == (0.0, 1.0)
    assert s.manager_calls is None and s.sr_task.percent() == "-"
    assert Rate.of(1, 2).percent() == "50.0 [9.5, 90.5]"


def test_by_family_groups_per_method_ablation_and_family_with_an_overall_row() -> None:
    family = {"t/a": "transfer", "t/b": "counting"}.__getitem__
    results = [
        _result("t/a", [True]),
        _result("t/b", [False]),
        _result("t/a", [True], method="static-plan"),
        _result("t/a", [False], ablation="wo-recovery"),
    ]
    table = by_family(results, family)
    assert set(table) == {
        ("harnesswam", "", "transfer"),
        ("harnesswam", "", "counting"),
        ("harnesswam", "", "all"),
        ("static-plan", "", "transfer"),
        ("static-plan", "", "all"),
        ("harnesswam", "wo-recovery", "transfer"),
        ("harnesswam", "wo-recovery", "all"),
    }
    assert table[("harnesswam", "", "all")].sr_task.value == 0.5 and table[("harnesswam", "", "all")].episodes == 2
    assert table[("harnesswam", "wo-recovery", "transfer")].sr_task.value == 0.0
