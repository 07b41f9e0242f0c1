"""The WAM protocol: a black-box local skill policy conditioned on a prompt.

A WAM may also take feedback: `feedback(observations)` after each executed chunk, with ``observations[k]`` the
observation after the chunk's action k (fewer when the loop cut the chunk short at an event or at the budget).
A WAM whose model keeps the executed frames in its memory needs it (LingBot-VA: `wam/websocket.py`); the scripted
executor has none. Every loop that executes chunks calls `feed_back(wam, observations)`, which calls it when the
WAM has it; the loop keeps only the current chunk's observations.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

from harnesswam.types import ActionChunk, Observation


@runtime_checkable
class WAM(Protocol):
    """A finite-horizon policy: `reset(prompt)` starts a skill, `infer(obs)` returns the next action chunk."""

    @property
    def metadata(self) -> dict[str, Any]:
        """Backend facts (name, action horizon, action dimension, camera keys)."""
        ...

    def reset(self, prompt: str) -> None:
        """Clear local state and condition the policy on the local skill instruction `prompt`."""
        ...

    def infer(self, obs: Observation) -> ActionChunk:
        """The next H actions for the current observation."""
        ...


def takes_feedback(wam: WAM) -> bool:
    """Whether `wam` has the optional `feedback(observations)` (module docstring)."""
    return callable(getattr(wam, "feedback", None))


def feed_back(wam: WAM, observations: Sequence[Observation]) -> None:
    """Hand the observations of the chunk just executed to `wam` when it takes feedback; else do nothing."""
    if takes_feedback(wam):
        wam.feedback(observations)  # type: ignore[attr-defined]
