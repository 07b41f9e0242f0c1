"""Every episode ends, whatever the Task Manager decides: a finite graph, bounded budgets and bounded replans.

A property test over random Task Manager answers on the real loop: `RandomReasoner` (a real `Reasoner`) answers
at random over the embedded reasoner (facts or none, its plan or a broken one or a refusal, any decision with any
revise flag and bindings, any goal verdict); the real tabletop env at 64 px (its task budget Omega shortened by
`ShortBudget` so an example takes seconds), the scripted executor with its default failures, the shipped progress
estimator, and small random `HarnessConfig` bounds and ablation switches. Per example: `run` returns, the trace
ends with ``episode_end``, and every bound the loop promises holds (control steps, decisions, revisions, attempts
per node, history invariance of executed nodes, a named exit status with a reason).
"""

from __future__ import annotations

import dataclasses
import random
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import pytest
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

from harnesswam.envs.tabletop.calibration import tabletop_calibration
from harnesswam.envs.tabletop.env import TabletopEpisode, make_tabletop
from harnesswam.envs.tabletop.executor import ScriptedExecutor
from harnesswam.manager.context import DecisionContext
from harnesswam.manager.manager import TaskManager
from harnesswam.manager.perception.perceiver import TabletopPerceiver
from harnesswam.manager.reasoners.base import CallDetails, Reasoner, Refusal, Reply
from harnesswam.manager.reasoners.embedded import EmbeddedReasoner
from harnesswam.progress.estimator import ProgressEstimator
from harnesswam.runtime.config import HarnessConfig
from harnesswam.runtime.harness import Harness, LoopOutcome
from harnesswam.runtime.trace import Trace
from harnesswam.skills.capabilities import CapabilityProfile
from harnesswam.skills.results import Violation
from harnesswam.state.facts import ReportedFact
from harnesswam.state.nodes import NodeStatus
from harnesswam.state.task import TaskState
from harnesswam.types import Decision, DecisionKind, ExitStatus, GoalVerdict, Observation, Outcome

D = DecisionKind

TASKS = (  # one task per family
    "tabletop/transfer-bin-v0",
    "tabletop/occlusion-search-v0",
    "tabletop/counting-press-v0",
    "tabletop/sequence-first-back-v0",
)
IMAGE = 64


def _without_budgets(profile: CapabilityProfile) -> CapabilityProfile:
    """The profile with no per-primitive budgets, so the drawn `default_node_budget` is every node's T_k."""
    doc = profile.to_json()
    for spec in doc["primitives"].values():
        spec.pop("budget", None)
    return CapabilityProfile.from_json(doc)


PROFILE = _without_budgets(CapabilityProfile.scripted_tabletop())
EXAMPLES = 16  # drawn examples, besides the explicit ones


# -- the random Task Manager -------------------------------------------------------------------------------------


def _broken_plans(plan: Any) -> list[Callable[[], Any]]:
    """Ways to spoil a plan document: not a plan, no node list, a malformed node, an unknown operator, a dangling
    dependency, a cycle. The projector must refuse each (or, unchecked, send it on as written)."""
    out: list[Callable[[], Any]] = [lambda: ["not", "a", "plan"], lambda: {"format": "harnesswam.plan/v1"}]
    nodes = plan.get("nodes") if isinstance(plan, dict) else None
    if isinstance(nodes, list) and nodes and all(isinstance(n, dict) for n in nodes):
        first, last = nodes[0], nodes[-1]
        out += [
            lambda: {**plan, "nodes": [{"id": 3, "op": None}, *nodes[1:]]},
            lambda: {**plan, "nodes": [{**first, "op": "juggle the cubes"}, *nodes[1:]]},
            lambda: {**plan, "nodes": [{**first, "deps": ["nowhere"]}, *nodes[1:]]},
            lambda: {**plan, "nodes": [{**first, "deps": [last["id"]]}, *nodes[1:]]} if len(nodes) > 1 else plan,
        ]
    return out


@dataclass
class RandomReasoner:
    """A `Reasoner` that answers at random (from `rng`) over the embedded reasoner.

    `perceive`: the embedded facts, or none. `plan`: the embedded plan, a broken one (`_broken_plans`) or a
    refusal. `decide`: the embedded rules' decision, or a random kind among all six with a random outcome, revise
    flag, facts (citing the keyframe, or none: an advance without them is turned into observe by the manager) and
    sometimes a binding of a declared variable to any known entity (or none). `verify_goal`: a coin.
    Every graph it is shown is kept in `graphs` (started nodes only), to check history invariance."""

    inner: EmbeddedReasoner
    rng: random.Random
    blind: float  # probability that a perception reports nothing
    refuse: float  # probability that a plan is refused
    broken: float  # probability that a plan is spoiled
    sensible: float  # probability that a decision is the embedded rules' own
    weights: tuple[int, ...]  # of the decision kinds of the random decisions, in `DecisionKind` order
    cite: float  # probability that a random decision carries the facts perceived in its keyframe
    name: str = "random"
    decides: int = 0
    calls: int = 0
    graphs: list[dict[str, tuple[str, dict[str, Any]]]] = field(default_factory=list)

    def perceive(self, state: TaskState, obs: Observation, keyframe: str) -> Reply[tuple[ReportedFact, ...]]:
        self._saw(state)
        if self.rng.random() < self.blind:
            return Reply((), CallDetails(self.name, 0.0))
        return self.inner.perceive(state, obs, keyframe)

    def plan(self, state: TaskState, violations: Sequence[Violation] = ()) -> Reply[Any | Refusal]:
        self._saw(state)
        reply, r = self.inner.plan(state, violations), self.rng.random()
        if r < self.refuse:
            return Reply(Refusal("a random refusal"), CallDetails(self.name, 0.0))
        if r < self.refuse + self.broken:
            return Reply(self.rng.choice(_broken_plans(reply.value))(), CallDetails(self.name, 0.0))
        return reply

    def decide(self, state: TaskState, context: DecisionContext, keyframe: str) -> Reply[Decision]:
        self._saw(state)
        self.decides += 1
        rng = self.rng
        if rng.random() < self.sensible:
            return self.inner.decide(state, context, keyframe)
        facts = self.inner.perceive(state, context.observation, keyframe).value if rng.random() < self.cite else ()
        bindings: dict[str, str | None] = {}
        if state.graph.variables and rng.random() < 0.3:
            entities: list[str | None] = [*sorted(state.belief.entities()), None]
            bindings[rng.choice(state.graph.variables).name] = rng.choice(entities)
        kind = rng.choices(list(DecisionKind), self.weights)[0]
        decision = Decision(
            rng.choice(list(Outcome)), kind, tuple(facts), bindings, rng.random() < 0.5, f"random {kind.value}"
        )
        return Reply(decision, CallDetails(self.name, 0.0))

    def verify_goal(self, state: TaskState, obs: Observation, keyframe: str) -> Reply[GoalVerdict]:
        self._saw(state)
        return Reply(GoalVerdict(self.rng.random() < 0.5, "a random verdict", (keyframe,)), CallDetails(self.name, 0.0))

    def _saw(self, state: TaskState) -> None:
        self.calls += 1
        graph = state.graph
        self.graphs.append({nid: (graph.status(nid).value, graph.node(nid).to_json()) for nid in graph.started()})


# -- the env with a shorter task budget --------------------------------------------------------------------------


class ShortBudget:
    """The real tabletop env with a shorter task budget Omega; everything else is the env's own."""

    def __init__(self, env: Any, step_budget: int) -> None:
        self._env, self.step_budget = env, step_budget

    def __getattr__(self, name: str) -> Any:
        return getattr(self._env, name)


@pytest.fixture(scope="module")
def estimator() -> Iterator[ProgressEstimator]:
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # on a shared 2-core machine one thread was 10x faster than two (measured)
    yield ProgressEstimator.load()
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def episodes() -> Iterator[dict[str, TabletopEpisode]]:
    built = {task: make_tabletop(task, render=True, image_size=IMAGE) for task in TASKS}
    yield built
    for ep in built.values():
        ep.close()


@dataclass(frozen=True)
class Case:
    task: str
    seed: int  # the env's, the executor's and the reasoner's
    budget: int  # the shortened task budget Omega
    config: HarnessConfig
    blind: float
    refuse: float
    broken: float
    sensible: float
    weights: tuple[int, ...]
    cite: float


@st.composite
def cases(draw: st.DrawFn) -> Case:
    config = HarnessConfig(
        default_node_budget=draw(st.integers(2, 25)),
        max_attempts=draw(st.integers(1, 3)),
        max_projection_failures=draw(st.integers(1, 3)),
        max_revisions=draw(st.integers(1, 4)),
        max_decisions=draw(st.integers(1, 20)),
        recovery_steps=draw(st.integers(1, 20)),
        periodic_steps=draw(st.integers(2, 20)),
        task_state=draw(st.booleans()),
        projection=draw(st.booleans()),
        progress_events=draw(st.booleans()),
        semantic_verification=draw(st.booleans()),
        recovery=draw(st.booleans()),
    )
    return Case(
        task=draw(st.sampled_from(TASKS)),
        seed=draw(st.integers(0, 10_000)),
        budget=draw(st.integers(20, 80)),
        config=config,
        blind=draw(st.floats(0.0, 0.3)),
        refuse=draw(st.floats(0.0, 0.1)),
        broken=draw(st.floats(0.0, 0.4)),
        sensible=draw(st.floats(0.0, 0.5)),
        weights=tuple(draw(st.lists(st.integers(0, 4), min_size=6, max_size=6).filter(any))),
        cite=draw(st.floats(0.0, 1.0)),
    )


def only(kind: DecisionKind, task: str, **changes: Any) -> Case:
    """A Task Manager whose random decisions are all `kind`, with evidence, at every (3-step) node budget: the
    explicit examples that make sure each decision kind, recovery, revision, the cognitive nodes and the goal
    verification are reached whatever the drawn examples happen to be."""
    weights = tuple(int(k is kind) for k in DecisionKind)
    config = HarnessConfig(default_node_budget=3, max_decisions=30)
    case = Case(task, 7, 60, config, blind=0.0, refuse=0.0, broken=0.0, sensible=0.0, weights=weights, cite=1.0)
    return dataclasses.replace(case, **changes)


# -- the property ------------------------------------------------------------------------------------------------


def _check_history(graphs: list[dict[str, tuple[str, dict[str, Any]]]]) -> None:
    """A started node never changes its definition nor disappears, and a done node stays done."""
    first: dict[str, dict[str, Any]] = {}
    done: set[str] = set()
    for i, graph in enumerate(graphs):
        assert set(first) <= set(graph), f"graph {i}: started node(s) {sorted(set(first) - set(graph))} vanished"
        for nid, (status, node) in graph.items():
            assert first.setdefault(nid, node) == node, f"graph {i}: started node {nid} changed: {node}"
            assert nid not in done or status == NodeStatus.DONE.value, f"graph {i}: done node {nid} is {status}"
            if status == NodeStatus.DONE.value:
                done.add(nid)


def _check_episode(case: Case, outcome: Any, records: list[dict[str, Any]], reasoner: RandomReasoner) -> None:
    cfg = case.config
    assert isinstance(outcome, LoopOutcome)
    assert isinstance(outcome.status, ExitStatus) and outcome.reason.strip(), outcome
    kinds = [r["kind"] for r in records]
    assert kinds[0] == "episode_start" and kinds[-1] == "episode_end" and kinds.count("episode_end") == 1, kinds
    end = records[-1]
    assert (end["status"], end["reason"], end["step"]) == (outcome.status.value, outcome.reason, outcome.steps)
    # control steps: the task budget Omega, plus at most one recovery drive begun before it was spent
    recovered = "recovery" in kinds
    assert outcome.steps <= case.budget + (cfg.recovery_steps if recovered else 0), (outcome.steps, case.budget)
    # Task Manager decisions: decide calls at events and cognitive nodes served
    decisions = reasoner.decides + kinds.count("acquire")
    assert decisions <= cfg.max_decisions, (decisions, cfg.max_decisions)
    # revisions: the ones applied, and the count the outcome reports
    revisions = kinds.count("revision")
    assert revisions <= cfg.max_revisions and outcome.replans <= cfg.max_revisions, (revisions, outcome.replans)
    assert outcome.replans == revisions, (outcome.replans, revisions)
    # Task Manager calls: each is one reasoner call; the outcome counts exactly the calls made
    assert outcome.manager_calls == end["calls"] == reasoner.calls, (outcome.manager_calls, reasoner.calls)
    # attempts per node
    attempts = Counter(r["node"] for r in records if r["kind"] == "node_start")
    assert max(attempts.values(), default=0) <= cfg.max_attempts, (attempts, cfg.max_attempts)
    # history invariance: a revision replaces only nodes that never started, and started nodes never change
    started: set[str] = set()
    for r in records:
        if r["kind"] == "node_start":
            started.add(r["node"])
        elif r["kind"] == "revision":
            assert not started & set(r["revision"]["replaced"]), (r["revision"], sorted(started))
    final = outcome.state
    if final is not None:
        graph = final.graph
        reasoner.graphs.append({nid: (graph.status(nid).value, graph.node(nid).to_json()) for nid in graph.started()})
    _check_history(reasoner.graphs)


def _note(seen: Counter[str], outcome: LoopOutcome, records: list[dict[str, Any]]) -> None:
    kinds = Counter(r["kind"] for r in records)
    notes = [f"status {outcome.status.value}"]
    notes += [k for k in ("recovery", "revision", "node_start", "acquire", "goal", "error") if kinds[k]]
    notes += [f"decision {r['decision']}" for r in records if r["kind"] == "decision"]
    infeasible = any(r["kind"] == "projection" and r["result"].get("status") == "infeasible" for r in records)
    notes += ["infeasible projection"] * infeasible
    for n in dict.fromkeys(notes):
        event(n)
        seen[n] += 1
    seen[f"reason: {outcome.reason[:90]}"] += 1


def test_every_episode_ends_within_its_bounds_whatever_the_task_manager_decides(estimator, episodes) -> None:
    seen: Counter[str] = Counter()

    @settings(
        max_examples=EXAMPLES,
        deadline=None,
        derandomize=True,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    )
    @given(case=cases())
    @example(case=only(D.ADVANCE, TASKS[0]))  # every node advanced: the goal verification is reached
    @example(case=only(D.ADVANCE, TASKS[1]))  # the cognitive nodes of the search are served
    @example(case=only(D.CONTINUE, TASKS[2]))
    @example(case=only(D.OBSERVE, TASKS[3]))
    @example(case=only(D.REPLAN, TASKS[0]))
    @example(case=only(D.RECOVER, TASKS[1]))
    @example(case=only(D.TERMINATE, TASKS[2]))
    @example(case=only(D.ADVANCE, TASKS[3], broken=1.0))  # every plan spoiled: infeasible projections
    def prop(case: Case) -> None:
        ep = episodes[case.task]
        env = ShortBudget(ep.env, case.budget)
        obs = env.reset(seed=case.seed)
        rng = random.Random(case.seed)
        inner = EmbeddedReasoner(TabletopPerceiver(tabletop_calibration()))
        odds = (case.blind, case.refuse, case.broken, case.sensible, case.weights, case.cite)
        reasoner = RandomReasoner(inner, rng, *odds)
        assert isinstance(reasoner, Reasoner)
        trace = Trace()
        harness = Harness(TaskManager(reasoner), estimator, PROFILE, case.config, trace)
        outcome = harness.run(env, ScriptedExecutor(ep.privileged, seed=case.seed), obs)
        _check_episode(case, outcome, trace.records, reasoner)
        _note(seen, outcome, trace.records)

    prop()
    print("\nrandom Task Manager episodes:", dict(sorted(seen.items())))
    # the examples reached what the bounds are about: every decision kind, recoveries, revisions, broken plans
    for kind in DecisionKind:
        assert seen[f"decision {kind.value}"], (kind, seen)
    for what in ("recovery", "revision", "infeasible projection", "acquire", "goal"):
        assert seen[what], (what, seen)
