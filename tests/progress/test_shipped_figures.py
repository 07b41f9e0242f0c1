"""The shipped progress checkpoint meets its documented targets on freshly recorded episodes it never saw.

docs/progress.md publishes the targets and the held-out figures; this records a small held-out set with today's
suite and executor (seeds 6000-6005, disjoint from the training seeds 2000-2099 and from the documented held-out
sets), evaluates the shipped checkpoint on it with the real commands, and asserts every target. MAE and AUROC
are asserted as they are; a rate over a few dozen segments (false completions, event precision and recall) fails
only when its 95 % Wilson interval lies wholly on the wrong side of the target, so that one event in 19 segments
does not count as a regression while a real drop does. Recording and evaluation are deterministic.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from harnesswam.cli import main

SEEDS, EPISODES = 6000, 6
POINT_TARGETS = {"mae": ("<=", 0.08), "completion_auroc": (">=", 0.95)}  # docs/progress.md
RATE_TARGETS = {  # metric: (direction, target, the segment count it is a share of)
    "false_completion_rate": ("<=", 0.05, "n_failed"),
    "event_precision": (">=", 0.9, None),  # a share of the completion events (about one per successful segment)
    "event_recall": (">=", 0.9, "n_success"),
}


def wilson(rate: float, n: int, z: float = 1.96) -> tuple[float, float]:
    """The 95 % Wilson score interval of a proportion observed as `rate` over `n` trials."""
    centre = (rate + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(rate * (1 - rate) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


@pytest.mark.slow
def test_the_shipped_checkpoint_meets_its_targets_on_fresh_episodes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = tmp_path / "heldout"
    args = ["demos", "--episodes", str(EPISODES), "--seed", str(SEEDS), "--failure-scale", "2.5", "--out", str(data)]
    assert main(args) == 0
    capsys.readouterr()
    assert main(["eval-progress", "--data", str(data), "--threads", "2"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["n_success"] >= 20 and metrics["n_failed"] >= 3, metrics  # enough segments to mean something
    missed = {
        name: metrics[name]
        for name, (op, bound) in POINT_TARGETS.items()
        if not (metrics[name] <= bound if op == "<=" else metrics[name] >= bound)
    }
    for name, (op, bound, count) in RATE_TARGETS.items():
        lo, hi = wilson(metrics[name], metrics[count or "n_success"])
        if (op == "<=" and lo > bound) or (op == ">=" and hi < bound):
            missed[name] = (metrics[name], (round(lo, 3), round(hi, 3)))
    assert not missed, f"targets missed on seeds {SEEDS}-{SEEDS + EPISODES - 1}: {missed}; all metrics: {metrics}"
