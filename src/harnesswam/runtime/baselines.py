"""The methods HarnessWAM is compared with on the same WAM (paper §Experiments), and `make_runner`, which builds any
of them.

- ``harnesswam``: Algorithm 1 with the components the config selects (`runtime/harness.py`).
- ``static-plan`` (WAM + Static Plan): the same reasoner makes one plan at the start, projected once by the
  compiler; its nodes run in order. A motor node ends at the progress estimator's completion event or at its node
  budget, without a Task Manager call (`StaticSwitching`). There is no memory (cognitive nodes are served from
  the current view alone, like "w/o task state"), no replanning (`planning.FixedPlan`: a replan ends the
  episode; variables bound by a cognitive node only fill in the prompts of the planned nodes) and no recovery.
  The final goal verification is kept, so the loop's own verdict means the same under every method; the judge
  scores the episode either way.
- ``whole-task`` (WAM + Whole Task, `WholeTask`): the WAM is reset once with the global instruction and runs for
  the whole task budget; no Task Manager, no plan, no progress events. The scripted tabletop executor understands
  only its canonical skill prompts, so under it this method holds still for the whole episode: that is what it
  measures there, and the executor is not taught whole instructions.
- ``oracle-upper-bound``: Algorithm 1 driven by a reasoner with privileged state and perfect verification
  (`envs/tabletop/oracle.py`). It is an upper bound, never a method: every output that shows it says so
  (`ORACLE_LABEL`).
"""

from __future__ import annotations

from harnesswam.envs.base import Env
from harnesswam.errors import UserError
from harnesswam.manager.manager import TaskManager
from harnesswam.manager.reasoners.base import ORACLE_LABEL, ORACLE_METHOD
from harnesswam.progress.base import ProgressModel
from harnesswam.runtime.components import (
    CheckedProjection,
    Components,
    CurrentViewOnly,
    NoRecovery,
    ProgressEvents,
)
from harnesswam.runtime.config import HarnessConfig
from harnesswam.runtime.harness import Harness
from harnesswam.runtime.planning import FixedPlan
from harnesswam.runtime.run import LoopOutcome
from harnesswam.runtime.trace import Trace
from harnesswam.skills.capabilities import CapabilityProfile
from harnesswam.types import Decision, DecisionKind, Event, EventKind, ExitStatus, Observation, Outcome
from harnesswam.wam.base import WAM, feed_back, takes_feedback

METHODS = ("harnesswam", "static-plan", "whole-task", ORACLE_METHOD)


def method_label(method: str) -> str:
    """How outputs name a method (the oracle always with its upper-bound label)."""
    return ORACLE_LABEL if method == ORACLE_METHOD else method


class StaticSwitching:
    """WAM + Static Plan: the completion event or the node budget advances the node; nothing asks the Task Manager."""

    def settle(self, event: Event) -> Decision:
        if event.kind is EventKind.LIKELY_COMPLETE:
            return Decision(Outcome.UNCERTAIN, DecisionKind.ADVANCE, reason="static plan: completion event")
        if event.kind is EventKind.BUDGET_EXHAUSTED:
            return Decision(Outcome.UNCERTAIN, DecisionKind.ADVANCE, reason="static plan: node budget spent")
        return Decision(Outcome.UNCERTAIN, DecisionKind.CONTINUE, reason=f"static plan: {event.kind.value} ignored")


def static_plan_components(config: HarnessConfig, profile: CapabilityProfile) -> Components:
    """The parts of WAM + Static Plan (module docstring)."""
    projector, events = CheckedProjection(profile), ProgressEvents(config)
    return Components(projector, events, StaticSwitching(), NoRecovery(), CurrentViewOnly(), FixedPlan)


class WholeTask:
    """WAM + Whole Task (module docstring): the same `run(env, wam, obs)` and trace as `Harness`."""

    planner = "none"

    def __init__(self, config: HarnessConfig | None = None, trace: Trace | None = None) -> None:
        self.config = config or HarnessConfig()
        self.trace = trace or Trace()

    def run(self, env: Env, wam: WAM, obs: Observation) -> LoopOutcome:
        trace, timer, node = self.trace, self.trace.timer, "task"
        trace.start(env, obs, "", self.planner)
        trace.keyframe(env.view())
        status, reason = ExitStatus.BUDGET, "WAM + Whole Task runs for the whole task budget"
        try:
            trace.write(
                "node_start",
                obs.step,
                node=node,
                op="whole task",
                node_kind="motor",
                prompt=env.instruction,
                attempt=1,
                budget=env.step_budget,
                q0=obs.embodiment().to_json(),
            )
            with timer.part("wam"):
                wam.reset(env.instruction)
            keep = takes_feedback(wam)
            while obs.step < env.step_budget:
                with timer.part("wam"):
                    chunk = wam.infer(obs)
                executed = []
                for action in chunk.actions:
                    with timer.part("sim"):
                        obs = env.step(action)
                        if keep:  # fed back after the chunk: deferred views must be rendered before the next step
                            obs.views()
                            executed.append(obs)
                    trace.frame(obs, None, node)
                    if obs.step >= env.step_budget:
                        break
                with timer.part("wam"):
                    feed_back(wam, executed)
            trace.write("node_end", obs.step, node=node, outcome="done", failure=None, reason=reason)
        except Exception as exc:  # the WAM or the env failed: status error, a complete trace
            status, reason = ExitStatus.ERROR, f"{type(exc).__name__}: {exc}"
            trace.error(obs.step, exc)
        finally:
            trace.keyframe(obs if status is ExitStatus.ERROR else env.view())
            trace.end(obs.step, status.value, reason, 0, 0, 0)
        return LoopOutcome(status, reason, obs.step, 0, 0, 0, None)


def make_runner(
    method: str,
    manager: TaskManager | None,
    progress: ProgressModel | None,
    profile: CapabilityProfile,
    config: HarnessConfig | None = None,
    trace: Trace | None = None,
) -> Harness | WholeTask:
    """The runner of `method` (`METHODS`). `manager` must hold the oracle reasoner for ``oracle-upper-bound``;
    ``whole-task`` needs neither a manager nor a progress model. Ablations apply to ``harnesswam`` (and the oracle)
    only."""
    config = config or HarnessConfig()
    if method not in METHODS:
        raise UserError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if method in ("static-plan", "whole-task") and config.ablation:
        raise UserError(f"the ablations ({config.ablation}) apply to harnesswam, not to the {method} baseline")
    if method == "whole-task":
        return WholeTask(config, trace)
    if manager is None or progress is None:
        raise UserError(f"method {method} needs a Task Manager and a progress model")
    parts = static_plan_components(config, profile) if method == "static-plan" else None
    return Harness(manager, progress, profile, config, trace, parts=parts)
