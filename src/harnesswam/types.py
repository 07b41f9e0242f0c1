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
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

from harnesswam.errors import UserError

if TYPE_CHECKING:  # arrays are numpy, but importing this module must not load it (the pure core uses it)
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


FACT_STATUSES = ("observed", "inferred", "unknown")  # epistemic status eta of a scene fact
_FACT_KEYS = ("subject", "predicate", "object", "value", "status", "confidence", "evidence")
_DECISION_KEYS = ("format", "outcome", "decision", "belief_delta", "binding_delta", "revise", "reason")
DECISION_FORMAT = "harnesswam.decision/v1"


@dataclass(frozen=True)
class Decision:
    """What the Task Manager returns at an event: outcome nu_k, decision d_k, belief and binding deltas, rho_k.

    `belief_delta` holds fact objects ``{subject, predicate, object, value, status, confidence, evidence}``
    (status in observed / inferred / unknown, confidence in [0, 1], evidence a list of keyframe ids);
    `binding_delta` maps variable names to entity ids (None unbinds). JSON: ``harnesswam.decision/v1``.
    """

    outcome: Outcome
    decision: DecisionKind
    belief_delta: tuple[Mapping[str, Any], ...] = ()
    binding_delta: Mapping[str, str | None] = field(default_factory=dict)
    revise: bool = False  # rho_k: whether the unexecuted suffix must be revised
    reason: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "outcome", Outcome(self.outcome))
        object.__setattr__(self, "decision", DecisionKind(self.decision))
        facts = tuple(MappingProxyType(_check_fact(f, f"belief_delta[{i}]")) for i, f in enumerate(self.belief_delta))
        object.__setattr__(self, "belief_delta", facts)
        object.__setattr__(self, "binding_delta", MappingProxyType(_check_bindings(self.binding_delta)))
        if not isinstance(self.revise, bool):
            raise UserError(f"decision: revise must be true or false, got {self.revise!r}")
        if not isinstance(self.reason, str) or len(self.reason) > 10_000:
            raise UserError("decision: reason must be a string of at most 10000 characters")

    def to_json(self) -> dict[str, Any]:
        return {
            "format": DECISION_FORMAT,
            "outcome": self.outcome.value,
            "decision": self.decision.value,
            "belief_delta": [{**f, "evidence": list(f["evidence"])} for f in self.belief_delta],
            "binding_delta": dict(self.binding_delta),
            "revise": self.revise,
            "reason": self.reason,
        }

    @classmethod
    def from_json(cls, data: Any) -> Decision:
        """Validate a decision object; errors are UserErrors naming the key."""
        if not isinstance(data, Mapping):
            raise UserError(f"decision: expected a JSON object, got {type(data).__name__}")
        unknown = sorted(set(data) - set(_DECISION_KEYS))
        if unknown:
            raise UserError(f"decision: unknown key(s) {unknown}")
        if data.get("format", DECISION_FORMAT) != DECISION_FORMAT:
            raise UserError(f"decision: format must be {DECISION_FORMAT!r}, got {data.get('format')!r}")
        for key in ("outcome", "decision"):
            if key not in data:
                raise UserError(f"decision: missing required key {key!r}")
        try:
            outcome, kind = Outcome(data["outcome"]), DecisionKind(data["decision"])
        except (ValueError, TypeError):
            raise UserError(
                f"decision: outcome must be one of {[o.value for o in Outcome]} and decision one of "
                f"{[d.value for d in DecisionKind]}, got {data['outcome']!r}, {data['decision']!r}"
            ) from None
        facts = data.get("belief_delta", [])
        if not isinstance(facts, list):
            raise UserError("decision: belief_delta must be a list of facts")
        return cls(
            outcome,
            kind,
            tuple(facts),
            data.get("binding_delta", {}),
            data.get("revise", False),
            data.get("reason", ""),
        )


def _check_fact(fact: Any, where: str) -> dict[str, Any]:
    if not isinstance(fact, Mapping):
        raise UserError(f"decision: {where} must be an object, got {type(fact).__name__}")
    unknown = sorted(set(fact) - set(_FACT_KEYS))
    if unknown:
        raise UserError(f"decision: {where}: unknown key(s) {unknown}")
    out = {
        "subject": fact.get("subject"),
        "predicate": fact.get("predicate"),
        "object": fact.get("object"),
        "value": fact.get("value", True),
        "status": fact.get("status"),
        "confidence": fact.get("confidence", 1.0),
        "evidence": fact.get("evidence", []),
    }
    for key in ("subject", "predicate"):
        if not isinstance(out[key], str) or not out[key] or len(out[key]) > 200:
            raise UserError(f"decision: {where}.{key} must be a non-empty string, got {out[key]!r}")
    if out["object"] is not None and (not isinstance(out["object"], str) or len(out["object"]) > 200):
        raise UserError(f"decision: {where}.object must be a string or null, got {out['object']!r}")
    value = out["value"]
    if value is not None and not isinstance(value, (bool, int, float, str)):
        raise UserError(f"decision: {where}.value must be a bool, number, string or null, got {value!r}")
    if isinstance(value, float) and not math.isfinite(value):
        raise UserError(f"decision: {where}.value must be finite, got {value!r}")
    if out["status"] not in FACT_STATUSES:
        raise UserError(f"decision: {where}.status must be one of {list(FACT_STATUSES)}, got {out['status']!r}")
    c = out["confidence"]
    if isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(c) or not 0.0 <= c <= 1.0:
        raise UserError(f"decision: {where}.confidence must be a number in [0, 1], got {c!r}")
    ev = out["evidence"]
    if not isinstance(ev, (list, tuple)) or not all(isinstance(e, str) and e and len(e) <= 200 for e in ev):
        raise UserError(f"decision: {where}.evidence must be a list of evidence ids, got {ev!r}")
    out["confidence"], out["evidence"] = float(c), tuple(ev)
    return out


def _check_bindings(value: Any) -> dict[str, str | None]:
    if not isinstance(value, Mapping):
        raise UserError(f"decision: binding_delta must be an object, got {type(value).__name__}")
    for var, ent in value.items():
        if not isinstance(var, str) or not _VAR.fullmatch(var):
            raise UserError(f"decision: binding_delta key {var!r} is not a variable name")
        if ent is not None and (not isinstance(ent, str) or not _ENTITY.fullmatch(ent)):
            raise UserError(f"decision: binding_delta.{var} must be an entity id or null, got {ent!r}")
    return dict(value)


_VAR = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,63}")
_ENTITY = re.compile(r"[a-z][a-z0-9_]{0,63}")
