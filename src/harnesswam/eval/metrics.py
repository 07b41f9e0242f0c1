"""Success rates as the paper reports them, each with a 95 % interval (paper §Experiments, eqs.
task_success_metric and subtask_success_metric).

- SR_task: the fraction of episodes in which every stage predicate psi holds (`EpisodeResult.stages`; the judge's,
  never the loop's verdict).
- SR_sub: the mean over episodes of the fraction of stage predicates that hold (a macro average: each episode
  counts once, whatever its number of stages).

Intervals are Wilson score intervals. For SR_task it is the usual binomial one. SR_sub is a mean of values in
[0, 1], not a count of successes; its interval is the Wilson interval at that mean and the number of episodes. A
value in [0, 1] with mean p has a variance of at most p(1 - p), the Bernoulli variance, so this interval is at
least as wide as one built from the values' own spread.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

from harnesswam.types import EpisodeResult, subtask_fraction

Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile


def wilson(successes: float, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a proportion `successes`/`n` ((0, 1) when n is 0)."""
    if n < 0 or not 0 <= successes <= n:
        raise ValueError(f"wilson: need 0 <= successes <= n, got {successes} of {n}")
    if n == 0:
        return (0.0, 1.0)
    p, d = successes / n, 1 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, centre - half), min(1.0, centre + half))


@dataclass(frozen=True)
class Rate:
    """A rate over `n` episodes with its 95 % Wilson interval (`value` is None when n is 0)."""

    value: float | None
    low: float
    high: float
    n: int

    @classmethod
    def of(cls, total: float, n: int) -> Rate:
        low, high = wilson(total, n)
        return cls(total / n if n else None, low, high, n)

    def to_json(self) -> dict[str, float | int | None]:
        return {"value": self.value, "low": self.low, "high": self.high, "n": self.n}

    def percent(self, digits: int = 1) -> str:
        """``61.7 [49.1, 73.0]`` (percent), or ``-`` without episodes."""
        if self.value is None:
            return "-"
        return f"{100 * self.value:.{digits}f} [{100 * self.low:.{digits}f}, {100 * self.high:.{digits}f}]"


def task_success(stages: Iterable[bool]) -> bool:
    """One episode's term of SR_task: every stage predicate holds (the empty product is 1)."""
    return all(stages)


@dataclass(frozen=True)
class Summary:
    """SR_task and SR_sub over a group of episodes, and the means of what each episode cost."""

    sr_task: Rate
    sr_sub: Rate
    episodes: int
    manager_calls: float | None  # means per episode (None without episodes)
    recoveries: float | None
    replans: float | None
    steps: float | None
    wall_time: float | None
    sr_rc: Rate | None = None  # RoboCerebra's SR_RC, when every episode's judge scored it (LIBERO)

    @classmethod
    def of(cls, results: Sequence[EpisodeResult]) -> Summary:
        n = len(results)
        wins = sum(task_success(r.stages.values()) for r in results)
        sub = math.fsum(subtask_fraction(r.stages.values()) for r in results)
        rc = None
        if results and all("sr_rc" in r.metrics for r in results):
            rc = Rate.of(math.fsum(r.metrics["sr_rc"] for r in results), n)

        def mean(values: Iterable[float]) -> float | None:
            return math.fsum(values) / n if n else None

        return cls(
            Rate.of(wins, n),
            Rate.of(sub, n),
            n,
            mean(r.manager_calls for r in results),
            mean(r.recoveries for r in results),
            mean(r.replans for r in results),
            mean(r.steps for r in results),
            mean(r.wall_time for r in results),
            rc,
        )

    def to_json(self) -> dict[str, object]:
        return {
            "sr_task": self.sr_task.to_json(),
            "sr_sub": self.sr_sub.to_json(),
            "episodes": self.episodes,
            "manager_calls": self.manager_calls,
            "recoveries": self.recoveries,
            "replans": self.replans,
            "steps": self.steps,
            "wall_time": self.wall_time,
            **({"sr_rc": self.sr_rc.to_json()} if self.sr_rc is not None else {}),
        }


def by_family(results: Iterable[EpisodeResult], family_of: Callable[[str], str]) -> dict[tuple[str, str, str], Summary]:
    """A `Summary` per (method, ablation, family), and per (method, ablation, "all") over every episode of the
    pair; `family_of` maps a task id to its family."""
    groups: dict[tuple[str, str, str], list[EpisodeResult]] = {}
    for r in results:
        for family in (family_of(r.task), "all"):
            groups.setdefault((r.method, r.ablation, family), []).append(r)
    return {key: Summary.of(group) for key, group in sorted(groups.items())}
