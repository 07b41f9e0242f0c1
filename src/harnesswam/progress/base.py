"""The progress-model protocol the runtime depends on, and its output record. Pure: no torch, no numpy.

`ProgressModel` is F_phi as the fast loop sees it: `reset(prompt)` when a skill starts, then `push(obs)` once per
control step, each returning a `ProgressEstimate` (p_t, c_t). `progress.estimator.ProgressEstimator` (torch) is
the shipped implementation; any object with these two methods plugs in. One that does not read the observation's
views (LIBERO's oracle signal, which reads simulator state) says so with ``reads_views = False``, and the loop then
renders no view for it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from harnesswam.types import Observation


@dataclass(frozen=True)
class ProgressEstimate:
    """One output of F_phi: progress p in [0,1], completion probability c in [0,1], interval distribution."""

    progress: float
    completion: float
    bins: tuple[float, ...] = ()
    step: int = 0  # frames pushed since the last reset (1 for the first estimate)


@runtime_checkable
class ProgressModel(Protocol):
    """Streaming progress estimation over one skill's observations."""

    def reset(self, prompt: str) -> None:
        """Start a new skill with this (canonical WAM) prompt; forgets earlier frames."""
        ...

    def push(self, obs: Observation) -> ProgressEstimate:
        """Add the newest observation and estimate progress p_t and completion c_t."""
        ...
