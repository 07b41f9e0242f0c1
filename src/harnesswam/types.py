"""Typed records that cross package boundaries: observations, actions, embodiment state, events, decisions.

Arrays are numpy; everything else is plain Python so that the pure core can use these without a simulator.
Conventions shared by every Env and WAM:

- ``Observation.agent_rgb`` / ``wrist_rgb``: HxWx3 uint8, row 0 at the top of the image.
- ``q``: arm joint positions in radians, shape (n_joints,), float64.
- ``u``: gripper opening in [0, 1]; 1 is fully open, 0 fully closed.
- An action is a float64 vector ``[q_target (n_joints), gripper_command]``; the gripper command is a target
  opening in [0, 1]. ``ActionChunk.actions`` stacks H of them, shape (H, n_joints + 1).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Observation:
    """What the robot perceives at one control step: two RGB views and its own proprioception."""

    agent_rgb: np.ndarray  # fixed third-person camera, HxWx3 uint8
    wrist_rgb: np.ndarray  # camera on the hand, HxWx3 uint8
    q: np.ndarray  # arm joint positions (rad), shape (n_joints,)
    u: float  # gripper opening in [0, 1], 1 = open
    step: int  # control-step index since reset

    def embodiment(self) -> EmbodimentState:
        """The arm and gripper state carried by this observation."""
        return EmbodimentState(q=tuple(float(x) for x in self.q), u=float(self.u))


@dataclass(frozen=True)
class EmbodimentState:
    """Arm joints and gripper opening: what recovery saves at a skill's start and drives back to."""

    q: tuple[float, ...]  # joint positions (rad)
    u: float  # gripper opening in [0, 1]

    def to_json(self) -> dict[str, Any]:
        return {"q": list(self.q), "u": self.u}

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> EmbodimentState:
        return cls(q=tuple(float(x) for x in data["q"]), u=float(data["u"]))


@dataclass(frozen=True)
class ActionChunk:
    """H consecutive actions returned by one WAM inference call."""

    actions: np.ndarray  # (H, n_joints + 1): joint targets then gripper command
    info: dict[str, Any] = field(default_factory=dict)  # backend-specific extras (timings, raw keys)

    def __post_init__(self) -> None:
        if self.actions.ndim != 2 or self.actions.shape[0] == 0:
            raise ValueError(f"ActionChunk.actions must have shape (H>0, action_dim), got {self.actions.shape}")

    @property
    def horizon(self) -> int:
        return int(self.actions.shape[0])


class EventKind(enum.StrEnum):
    """Why the fast loop hands control to the Task Manager."""

    LIKELY_COMPLETE = "likely_complete"  # progress and completion probability crossed the completion threshold
    STALL = "stall"  # no progress gain over a window
    REGRESSION = "regression"  # progress fell back markedly
    BUDGET_EXHAUSTED = "budget_exhausted"  # the node's step budget is spent
    CONDITION_CHANGE = "condition_change"  # a binding or scene condition changed
    PERIODIC = "periodic"  # fixed-interval trigger (the "w/o progress events" ablation)


@dataclass(frozen=True)
class Event:
    """A candidate milestone raised by the fast loop."""

    kind: EventKind
    step: int  # control step (since the node started) at which it fired
    node_id: str | None = None  # the active node, if any
    progress: float | None = None  # latest progress estimate p_t
    completion: float | None = None  # latest completion probability c_t
    detail: str = ""  # human-readable why


class Outcome(enum.StrEnum):
    """The physical effect the Task Manager reads from the evidence (nu_k)."""

    SUCCESS = "success"
    FAILURE = "failure"
    UNCERTAIN = "uncertain"


class DecisionKind(enum.StrEnum):
    """What the Task Manager decides at an event (d_k)."""

    CONTINUE = "continue"
    ADVANCE = "advance"
    OBSERVE = "observe"
    REPLAN = "replan"
    RECOVER = "recover"
    TERMINATE = "terminate"


class ExitStatus(enum.StrEnum):
    """How an episode ended; every episode writes exactly one."""

    SUCCESS = "success"
    FAILURE = "failure"
    BUDGET = "budget"
    ERROR = "error"
