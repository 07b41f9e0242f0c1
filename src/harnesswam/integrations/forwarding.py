"""The harness inverted into a per-observation policy: the `ForwardingEnv` a harness episode runs against on a worker
thread when someone else's loop owns the simulator (`harness_server` for vla-eval, `robomemarena` for RoboMemArena's
runner).

Its `step(action)` hands the action to the caller's side (``exchange``) and blocks until the caller's next
observation arrives; `observe`, `view` and `embodiment_state` read the last observation; `drive_to` (recovery) is a
series of `step` calls, so recovery goes out as ordinary actions (here joint targets, ``[q, u]``; an action space
without joint targets overrides `drive_to`). When the caller ends the episode first, ``exchange`` raises
`BenchmarkEnded` (or `BenchmarkGone`) in the harness thread, which ends the harness's loop with that status.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from harnesswam.errors import UserError
from harnesswam.types import EmbodimentState, EpisodeEnd, ExitStatus, Observation

# drive_to's stopping rule, as envs/tabletop/core.py's: joints and gripper close to the target, the arm at rest
DRIVE_TOL_Q, DRIVE_TOL_U, DRIVE_TOL_QVEL, CONTROL_DT = 0.01, 0.03, 0.05, 0.05


class BenchmarkEnded(EpisodeEnd):
    """The benchmark ended the episode (its step limit or its own success check) before the harness finished."""

    status = ExitStatus.BUDGET


class BenchmarkGone(EpisodeEnd):
    """The benchmark disconnected, or an action was not delivered in time: the episode cannot go on."""

    status = ExitStatus.ERROR


class Exchange(Protocol):
    """The caller's side of a forwarded episode."""

    def exchange(self, action: np.ndarray) -> Observation:
        """Hand `action` out and return the next observation (raises an `EpisodeEnd` once the episode is over)."""
        ...


class ForwardingEnv:
    """The `envs.base.Env` of a forwarded episode: actions go to the caller, observations come back (module doc)."""

    def __init__(self, session: Exchange, task_id: str, instruction: str, step_budget: int, first: Observation):
        self.task_id, self.instruction, self.step_budget = task_id, instruction, step_budget
        self._session, self._obs, self._prev = session, first, first

    def reset(self, seed: int | None = None) -> Observation:
        if self._obs.step != 0:
            raise UserError("a served episode is reset by its benchmark, not by the harness")
        return self._obs

    def step(self, action: np.ndarray) -> Observation:
        self._prev, self._obs = self._obs, self._session.exchange(np.asarray(action, dtype=np.float64))
        return self._obs

    def observe(self) -> Observation:
        return self._obs

    def view(self) -> Observation:
        return self._obs

    def embodiment_state(self) -> EmbodimentState:
        return self._obs.embodiment()

    def drive_to(self, target: EmbodimentState, max_steps: int) -> Observation:
        """Recovery as actions: command `target` until joints and gripper are within tolerance and the arm is at
        rest (its speed estimated from the last two observations), or `max_steps` steps."""
        q0 = np.asarray(target.q, dtype=np.float64)
        action = np.concatenate([q0, [float(target.u)]])
        for _ in range(max_steps):
            q = np.asarray(self._obs.q)
            speed = np.max(np.abs(q - np.asarray(self._prev.q))) / CONTROL_DT
            near = np.max(np.abs(q - q0)) < DRIVE_TOL_Q and abs(self._obs.u - target.u) < DRIVE_TOL_U
            if near and (speed < DRIVE_TOL_QVEL or self._obs.step == 0):
                break
            self.step(action)
        return self._obs

    def close(self) -> None:
        """Nothing to release: the benchmark owns the simulator."""


def hold(obs: Observation) -> np.ndarray:
    """The action that keeps the arm where it is: the current joints and gripper opening."""
    return np.concatenate([np.asarray(obs.q, dtype=np.float64), [float(obs.u)]])


def public_url(url: str) -> str:
    """`url` without any user:password part (what may be printed and recorded of an endpoint)."""
    from urllib.parse import urlsplit, urlunsplit

    parts = urlsplit(url)
    if "@" not in parts.netloc:
        return url
    return urlunsplit(parts._replace(netloc=parts.netloc.rsplit("@", 1)[1]))
