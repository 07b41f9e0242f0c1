"""Typed records that cross package boundaries: observations, actions, embodiment state, events, decisions,
the exceptions that end an episode and its exit record.

Arrays are numpy; everything else is plain Python so that the pure core can use these without a simulator.
Conventions shared by every Env and WAM:

- ``Observation.agent_rgb`` / ``wrist_rgb``: HxWx3 uint8, row 0 at the top of the image. An env may hand out
  an observation whose views are rendered when first read (`Observation.deferred`): read them before the env
  moves on, or keep the arrays.
- ``q``: arm joint positions in radians, shape (n_joints,), float64.
- ``u``: gripper opening in [0, 1]; 1 is fully open, 0 fully closed.
- An action is a float64 vector ``[q_target (n_joints), gripper_command]``; the gripper command is a target
  opening in [0, 1]. ``ActionChunk.actions`` stacks H of them, shape (H, n_joints + 1).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

from harnesswam.errors import HarnessError, UserError

if TYPE_CHECKING:  # arrays are numpy, but importing this module must not load it (the pure core uses it)
    import numpy as np

    from harnesswam.state.facts import ReportedFact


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

    def views(self) -> tuple[np.ndarray, np.ndarray]:
        """(agent view, wrist view), rendered now if this observation was deferred."""
        return self.agent_rgb, self.wrist_rgb

    @classmethod
    def deferred(cls, views: Callable[[], tuple[np.ndarray, np.ndarray]], q: np.ndarray, u: float, step: int):
        """An observation whose two views are rendered by `views()` when either is first read, then kept: a
        consumer that never looks (a WAM that reads state, a loop with no progress model) costs no rendering.
        `views` must raise if the world has moved on since this observation's step."""
        obs = object.__new__(_DeferredObservation)
        for name, value in (("q", q), ("u", u), ("step", step), ("_views", views)):
            object.__setattr__(obs, name, value)
        return obs


class _DeferredObservation(Observation):
    """`Observation.deferred`: ``agent_rgb`` and ``wrist_rgb`` are set on first read."""

    def __getattr__(self, name: str) -> Any:  # only called for attributes not set yet
        if name not in ("agent_rgb", "wrist_rgb") or "_views" not in self.__dict__:
            raise AttributeError(name)
        agent, wrist = self.__dict__["_views"]()
        object.__setattr__(self, "agent_rgb", agent)
        object.__setattr__(self, "wrist_rgb", wrist)
        return agent if name == "agent_rgb" else wrist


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


DECISION_FORMAT = "harnesswam.decision/v1"
EPISODE_FORMAT = "harnesswam.episode/v1"


@dataclass(frozen=True)
class Decision:
    """What the Task Manager returns at an event: outcome nu_k, decision d_k, belief and binding deltas, rho_k.

    The typed record the loop passes around. A reasoner's JSON reply (``harnesswam.decision/v1``) becomes one
    through `harnesswam.manager.schema.parse_decision`, which owns the validation; here only the field types are
    checked. `belief_delta` holds `ReportedFact`s (applicable by construction); `binding_delta` maps variable
    names to entity ids (None unbinds).
    """

    outcome: Outcome
    decision: DecisionKind
    belief_delta: tuple[ReportedFact, ...] = ()
    binding_delta: Mapping[str, str | None] = field(default_factory=dict)
    revise: bool = False  # rho_k: whether the unexecuted suffix must be revised
    reason: str = ""

    def __post_init__(self) -> None:
        from harnesswam.state.facts import ReportedFact  # the belief owns the fact rules; imported on use

        object.__setattr__(self, "outcome", _enum(Outcome, self.outcome, "outcome"))
        object.__setattr__(self, "decision", _enum(DecisionKind, self.decision, "decision"))
        facts = tuple(self.belief_delta)
        if not all(isinstance(f, ReportedFact) for f in facts):
            raise UserError(f"decision: belief_delta must hold ReportedFacts, got {facts!r}")
        object.__setattr__(self, "belief_delta", facts)
        bindings = dict(self.binding_delta)
        if not all(isinstance(k, str) and (v is None or isinstance(v, str)) for k, v in bindings.items()):
            raise UserError(f"decision: binding_delta must map variable names to entity ids or None, got {bindings}")
        object.__setattr__(self, "binding_delta", MappingProxyType(bindings))
        if not isinstance(self.revise, bool) or not isinstance(self.reason, str):
            raise UserError(f"decision: revise must be a bool and reason a str, got {self.revise!r}, {self.reason!r}")

    def to_json(self) -> dict[str, Any]:
        return {
            "format": DECISION_FORMAT,
            "outcome": self.outcome.value,
            "decision": self.decision.value,
            "belief_delta": [f.to_json() for f in self.belief_delta],
            "binding_delta": dict(self.binding_delta),
            "revise": self.revise,
            "reason": self.reason,
        }


@dataclass(frozen=True)
class GoalVerdict:
    """Whether the instruction's goal holds, as the Task Manager judges it from the views and its belief."""

    satisfied: bool
    reason: str = ""
    evidence: tuple[str, ...] = ()  # keyframe ids the verdict rests on

    def __post_init__(self) -> None:
        if not isinstance(self.satisfied, bool) or not isinstance(self.reason, str):
            raise UserError(f"verdict: satisfied must be a bool and reason a str, got {self.satisfied!r}")
        object.__setattr__(self, "evidence", tuple(self.evidence))
        if not all(isinstance(e, str) and e for e in self.evidence):
            raise UserError(f"verdict: evidence must be keyframe ids, got {self.evidence!r}")


def _enum(kind: type[enum.StrEnum], value: Any, where: str) -> Any:
    try:
        return kind(value)
    except ValueError:
        raise UserError(f"{where} must be one of {[k.value for k in kind]}, got {value!r}") from None


def subtask_fraction(stages: Iterable[bool]) -> float:
    """The per-episode term of SR_sub (paper eq. subtask_success_metric): the fraction of stage predicates that
    hold; 1.0 for a task without stages (vacuously complete, as SR_task's empty product is 1)."""
    values = tuple(stages)
    return sum(values) / len(values) if values else 1.0


# -- how an episode ends ------------------------------------------------------------------------------------------


class EpisodeEnd(HarnessError):
    """Raised to end an episode; each subclass is one cause and maps to one `ExitStatus`."""

    status: ExitStatus = ExitStatus.ERROR

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class Terminated(EpisodeEnd):
    """The Task Manager decided terminate, or no feasible plan could be found."""

    status = ExitStatus.FAILURE


class BudgetExhausted(EpisodeEnd):
    """The task budget (control steps) is spent."""

    status = ExitStatus.BUDGET


class EpisodeError(EpisodeEnd):
    """A component raised unexpectedly; the reason names it (the original exception is the __cause__)."""

    status = ExitStatus.ERROR


@dataclass(frozen=True)
class EpisodeResult:
    """The one exit record of an episode (``harnesswam.episode/v1``); SR_sub is derived from the stages."""

    task: str  # task id, e.g. "tabletop/occlusion-drawer-v0"
    seed: int
    method: str  # e.g. "harnesswam", "wam+whole-task"
    ablation: str  # "" for the full method, else the ablation's name
    status: ExitStatus
    reason: str  # why it ended, in words
    stages: Mapping[str, bool]  # stage name -> reached, in the task's stage order
    steps: int  # control steps executed
    wall_time: float  # seconds
    manager_calls: int  # Task Manager calls (initialize, plan, acquire, decide, observe, verify_goal)
    recoveries: int
    replans: int
    trace: str | None = None  # path of the episode trace, if one was written
    # what produced the figures where it is not the default (e.g. "oracle-perception"): every table shows it
    labels: tuple[str, ...] = ()
    metrics: Mapping[str, float] = field(default_factory=dict)  # the judge's further scores (LIBERO: "sr_rc")

    def __post_init__(self) -> None:
        object.__setattr__(self, "status", _enum(ExitStatus, self.status, "episode: status"))
        labels = self.labels
        if isinstance(labels, str) or not all(isinstance(x, str) and x for x in labels):
            raise UserError(f"episode: labels must be a list of non-empty strings, got {labels!r}")
        object.__setattr__(self, "labels", tuple(labels))
        metrics = dict(self.metrics) if isinstance(self.metrics, Mapping) else None
        if metrics is None or not all(
            isinstance(k, str) and k and not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)
            for k, v in metrics.items()
        ):
            raise UserError(f"episode: metrics must map names to finite numbers, got {self.metrics!r}")
        object.__setattr__(self, "metrics", MappingProxyType({k: float(v) for k, v in metrics.items()}))
        stages = dict(self.stages)
        if not all(isinstance(k, str) and k and isinstance(v, bool) for k, v in stages.items()):
            raise UserError(f"episode: stages must map stage names to booleans, got {stages}")
        object.__setattr__(self, "stages", MappingProxyType(stages))
        for name in ("seed", "steps", "manager_calls", "recoveries", "replans"):
            value = getattr(self, name)
            if type(value) is not int or (value < 0 and name != "seed"):
                raise UserError(
                    f"episode: {name} must be a {'' if name == 'seed' else 'non-negative '}int, got {value!r}"
                )
        wall = self.wall_time
        if isinstance(wall, bool) or not isinstance(wall, (int, float)) or not math.isfinite(wall) or wall < 0:
            raise UserError(f"episode: wall_time must be a finite number of seconds >= 0, got {wall!r}")
        object.__setattr__(self, "wall_time", float(wall))
        for name in ("task", "method", "ablation", "reason"):
            if not isinstance(getattr(self, name), str):
                raise UserError(f"episode: {name} must be a string, got {getattr(self, name)!r}")
        if self.trace is not None and not isinstance(self.trace, str):
            raise UserError(f"episode: trace must be a path string or null, got {self.trace!r}")

    @property
    def sr_sub(self) -> float:
        """SR_sub of the episode (`subtask_fraction` of its stages)."""
        return subtask_fraction(self.stages.values())

    @property
    def success(self) -> bool:
        """The loop's own verdict (status success). Scores use the judge's stages instead (`eval.metrics`)."""
        return self.status is ExitStatus.SUCCESS

    def to_json(self) -> dict[str, Any]:
        """The record; ``labels`` and ``metrics`` only when there are any (the tabletop suite's records have none)."""
        extra: dict[str, Any] = {"labels": list(self.labels)} if self.labels else {}
        if self.metrics:
            extra["metrics"] = dict(self.metrics)
        return {
            "format": EPISODE_FORMAT,
            **{k: getattr(self, k) for k in _EPISODE_KEYS},
            "status": self.status.value,
            "stages": dict(self.stages),
            "sr_sub": self.sr_sub,
            **extra,
        }

    @classmethod
    def from_json(cls, data: Any) -> EpisodeResult:
        """Read a record written by `to_json`; unknown or missing keys, or a stale sr_sub, raise UserError."""
        keys = ("format", *_EPISODE_KEYS, "sr_sub")
        if not isinstance(data, Mapping) or not set(keys) <= set(data) <= set(keys) | set(_OPTIONAL_KEYS):
            got = sorted(data) if isinstance(data, Mapping) else type(data).__name__
            raise UserError(
                f"episode: expected an object with keys {sorted(keys)} (and optionally {list(_OPTIONAL_KEYS)}), "
                f"got {got}"
            )
        if data["format"] != EPISODE_FORMAT:
            raise UserError(f"episode: format must be {EPISODE_FORMAT!r}, got {data['format']!r}")
        if not isinstance(data.get("labels", []), list):
            raise UserError(f"episode: labels must be a list of strings, got {data['labels']!r}")
        result = cls(**{k: data[k] for k in (*_EPISODE_KEYS, *_OPTIONAL_KEYS) if k in data})
        if data["sr_sub"] != result.sr_sub:
            raise UserError(f"episode: sr_sub {data['sr_sub']!r} disagrees with its stages ({result.sr_sub})")
        return result


_OPTIONAL_KEYS = ("labels", "metrics")
_EPISODE_KEYS = (
    "task",
    "seed",
    "method",
    "ablation",
    "status",
    "reason",
    "stages",
    "steps",
    "wall_time",
    "manager_calls",
    "recoveries",
    "replans",
    "trace",
)
