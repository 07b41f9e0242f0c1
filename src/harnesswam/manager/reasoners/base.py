"""What a reasoner is: the part of the Task Manager that reads the views and the task state and answers.

The `TaskManager` (`manager/manager.py`) owns the task state; a `Reasoner` only answers questions about it and
changes nothing. Every method gets a keyframe id: the manager stored the observation the question is about in the
evidence store under that id before asking, so observed facts and verdicts can cite it.

- `perceive(state, obs, keyframe)`: the scene facts read off one observation (the initial belief B_0, and the
  evidence a cognitive node acquires).
- `plan(state, violations)`: a raw ``harnesswam.plan/v1`` document in the open vocabulary (the compiler, never the
  reasoner, projects it onto executable skills), or a `Refusal` when no plan can be given (an instruction the
  reasoner cannot parse): the manager ends the episode with the refusal's reason, it never guesses a plan.
- `decide(state, context, keyframe)`: the `Decision` at an event.
- `verify_goal(state, obs, keyframe)`: the `GoalVerdict` at the end.

Each returns a `Reply`: the validated value and a `CallDetails` saying how it was obtained (latency, tokens,
attempts, every raw reply, why rejected replies were rejected, and the fallback reason when no reply was usable
and a safe value was put in its place). The manager records the details in memory (`TaskMemory.record_call`).
A reasoner never raises out of these methods for anything a model or server does (malformed, invalid, empty or
huge replies, timeouts, refused connections, HTTP errors): it retries within its bounds and then falls back to
a safe value (a decision to observe, or to terminate with the reason), saying so in `fallback`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Generic, Protocol, TypeVar, runtime_checkable

if TYPE_CHECKING:
    from harnesswam.manager.context import DecisionContext
    from harnesswam.skills.results import Violation
    from harnesswam.state.facts import ReportedFact
    from harnesswam.state.task import TaskState
    from harnesswam.types import Decision, GoalVerdict, Observation

T = TypeVar("T")

# The oracle upper bound (`envs/tabletop/oracle.py`) reads privileged simulator state; these name it wherever it
# appears (here, so that the runtime and reports can use them without importing a simulator).
ORACLE_LABEL = "oracle (upper bound: privileged state and perfect verification)"  # on every reasoner call record
ORACLE_METHOD = "oracle-upper-bound"  # its method name: EpisodeResult.method, trace file names, --method


@dataclass(frozen=True)
class Refusal:
    """No plan: the reasoner cannot give one (e.g. an instruction it cannot parse); `reason` says why."""

    reason: str


@dataclass(frozen=True)
class CallDetails:
    """How a reply was obtained; the fields of `state.memory.ReasonerCall` without index, kind and step."""

    reasoner: str  # e.g. "embedded", "vlm:<model>"
    latency_s: float
    attempts: int = 1
    prompt_tokens: int | None = None
    completion_tokens: int | None = None
    raw: tuple[str, ...] = ()
    errors: tuple[str, ...] = ()
    fallback: str | None = None

    def record_fields(self) -> dict[str, Any]:
        """Keyword arguments for `TaskMemory.record_call` after (kind, reasoner, step, latency_s)."""
        return {
            "attempts": self.attempts,
            "prompt_tokens": self.prompt_tokens,
            "completion_tokens": self.completion_tokens,
            "raw": self.raw,
            "errors": self.errors,
            "fallback": self.fallback,
        }


@dataclass(frozen=True)
class Reply(Generic[T]):
    """A reasoner's answer: the validated value and how it was obtained."""

    value: T
    details: CallDetails = field(default_factory=lambda: CallDetails("unknown", 0.0))


@runtime_checkable
class Reasoner(Protocol):
    """Answers the Task Manager's four questions; see the module docstring."""

    name: str

    def perceive(self, state: TaskState, obs: Observation, keyframe: str) -> Reply[tuple[ReportedFact, ...]]:
        """The scene facts visible in `obs` (observed facts cite `keyframe`)."""
        ...

    def plan(self, state: TaskState, violations: Sequence[Violation] = ()) -> Reply[Any | Refusal]:
        """A raw plan document for the state's instruction, belief and memory, or a `Refusal`."""
        ...

    def decide(self, state: TaskState, context: DecisionContext, keyframe: str) -> Reply[Decision]:
        """The decision at `context.event`; `keyframe` holds `context.observation`."""
        ...

    def verify_goal(self, state: TaskState, obs: Observation, keyframe: str) -> Reply[GoalVerdict]:
        """Whether the instruction's goal holds in `obs` and the belief."""
        ...
