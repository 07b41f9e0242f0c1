"""The `TaskManager` protocol: what the runtime asks of the slow loop (Algorithm 1).

`initialize` reads the instruction and first observation into a task state (belief B_0, memory M_0), `plan`
proposes a raw ``harnesswam.plan/v1`` document (given the violations of a failed projection when replanning),
`decide` answers an event with a `Decision` that it has already applied to the state, and `verify_goal` judges
whether the instruction's goal holds. A Task Manager never sees privileged simulator state: at an event it gets a
`DecisionContext` and nothing else.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

if TYPE_CHECKING:
    from harnesswam.manager.context import DecisionContext
    from harnesswam.skills.results import Violation
    from harnesswam.state.task import TaskState
    from harnesswam.types import Decision, GoalVerdict, Observation


@runtime_checkable
class TaskManager(Protocol):
    """The slow loop: initial belief, plans, decisions at events, the goal verdict."""

    def initialize(self, instruction: str, obs: Observation) -> TaskState:
        """The task state at the start: the belief read off `obs`, empty memory, no graph yet."""
        ...

    def plan(self, state: TaskState, violations: Sequence[Violation] = ()) -> Any:
        """A raw harnesswam.plan/v1 document; `violations` are those of the last failed projection, if any."""
        ...

    def decide(self, state: TaskState, context: DecisionContext) -> Decision:
        """The decision at an event; its belief and binding deltas are applied to `state` before it returns."""
        ...

    def verify_goal(self, state: TaskState, obs: Observation) -> GoalVerdict:
        """Whether the instruction's goal holds in `obs` and the belief."""
        ...
