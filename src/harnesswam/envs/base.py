"""The Env protocol the runtime drives: observations out, joint-space actions in, metrics on the side.

The Task Manager may see only what `observe()` returns and the instruction. `subtask_status()` and
`reference_plan()` read simulator truth; they exist for scoring and plan diagnostics and must never be passed
to a Task Manager.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from harnesswam.types import EmbodimentState, Observation


@runtime_checkable
class Env(Protocol):
    """One robot episode at a time: reset, step joint-position actions, observe, score."""

    task_id: str  # stable id, e.g. "tabletop/occlusion-drawer-v0"
    instruction: str  # the natural-language task x of the current episode
    step_budget: int  # task-level control-step budget Omega of the current episode

    def reset(self, seed: int | None = None) -> Observation:
        """Start a new episode (same seed, same episode) and return the first observation."""
        ...

    def step(self, action: np.ndarray) -> Observation:
        """Apply one action [q_target..., gripper] (clipped for safety) for one control step."""
        ...

    def observe(self) -> Observation:
        """The current observation, without advancing time."""
        ...

    def embodiment_state(self) -> EmbodimentState:
        """Current arm joints and gripper opening."""
        ...

    def drive_to(self, target: EmbodimentState, max_steps: int) -> Observation:
        """Recovery: multi-step joint-space control of arm and gripper toward `target`; the scene is untouched."""
        ...

    def subtask_status(self) -> tuple[bool, ...]:
        """Stage predicates psi_1..psi_K of the current episode (simulator truth; for metrics only)."""
        ...

    def reference_plan(self) -> dict[str, Any]:
        """The reference decomposition in the raw-plan format (for plan diagnostics and demos only)."""
        ...
