"""`HarnessConfig`: every knob of the loop in one frozen record, the five ablations as one switch each, and presets.

The ablations are those of the paper's ablation table (§Experiments). Each switch selects a component
(`runtime/components.py`); the loop itself never tests a switch:

- ``task_state=False`` ("w/o task state"): the Task Manager decides from the current views and the instruction
  only: no belief, no memory, no bindings (the runtime keeps its graph to execute).
- ``projection=False`` ("w/o executable projection"): raw plan nodes go to the WAM as prompts, unchecked.
- ``progress_events=False`` ("w/o progress events"): the Task Manager is called every `periodic_steps` control
  steps instead of at progress events.
- ``semantic_verification=False`` ("progress-only switching"): the estimator's completion event advances the
  node without the Task Manager verifying the outcome.
- ``recovery=False`` ("w/o recovery"): a detected failure or an exhausted node budget ends the episode instead
  of restoring the embodiment and retrying or revising.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from harnesswam.errors import UserError
from harnesswam.progress.events import MilestoneConfig


@dataclass(frozen=True)
class HarnessConfig:
    """The loop's settings (see the module docstring for the ablation switches)."""

    # -- budgets: together with a finite graph they bound every episode ------------------------------------------
    default_node_budget: int = 600  # T_k (control steps) of a motor node whose plan and profile give none (30 s)
    max_attempts: int = 3  # attempts of one node (the first plus retries) before the episode ends
    max_projection_failures: int = 3  # consecutive infeasible projections (replans with violations) tolerated
    max_revisions: int = 12  # plan revisions (replans and reprojections) in one episode
    max_decisions: int = 400  # Task Manager decisions in one episode (cognitive nodes and events together)
    # -- recovery -----------------------------------------------------------------------------------------------
    recovery_steps: int = 150  # control steps `Env.drive_to` may take to restore (q0, u0)
    # -- events -------------------------------------------------------------------------------------------------
    milestones: MilestoneConfig = field(default_factory=MilestoneConfig)  # the progress-event thresholds
    summary_window: int = 20  # progress estimates in the summary s_hat given to the Task Manager
    periodic_steps: int = 40  # the fixed call interval of the "w/o progress events" ablation (2 s)
    # -- ablation switches (all True: the full method) ----------------------------------------------------------
    task_state: bool = True
    projection: bool = True
    progress_events: bool = True
    semantic_verification: bool = True
    recovery: bool = True

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.type == "int" and (type(value) is not int or value < 1):
                raise UserError(f"harness config: {f.name} must be a positive integer, got {value!r}")
            if f.type == "bool" and not isinstance(value, bool):
                raise UserError(f"harness config: {f.name} must be true or false, got {value!r}")
        if not isinstance(self.milestones, MilestoneConfig):
            raise UserError(f"harness config: milestones must be a MilestoneConfig, got {self.milestones!r}")

    @property
    def ablation(self) -> str:
        """The name of the ablation this config is ("" for the full method, "+"-joined when several are off)."""
        return "+".join(name for name, switch in ABLATIONS.items() if not getattr(self, switch))


ABLATIONS: Mapping[str, str] = MappingProxyType(
    {
        "wo-task-state": "task_state",
        "wo-projection": "projection",
        "wo-progress-events": "progress_events",
        "progress-only": "semantic_verification",
        "wo-recovery": "recovery",
    }
)  # ablation name -> the switch it turns off


def preset(name: str = "harnesswam") -> HarnessConfig:
    """The full method ("harnesswam") or one ablation by name (`ABLATIONS`)."""
    if name == "harnesswam":
        return HarnessConfig()
    if name not in ABLATIONS:
        raise UserError(f"unknown harness preset {name!r}; choose harnesswam or one of {sorted(ABLATIONS)}")
    return dataclasses.replace(HarnessConfig(), **{ABLATIONS[name]: False})


PRESETS = ("harnesswam", *ABLATIONS)
