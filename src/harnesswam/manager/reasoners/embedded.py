"""The embedded reasoner: RGB perception, the instruction parser and the decision rules, no model (the CPU default).

`EmbeddedReasoner(perceiver, reader=parse_instruction, name="embedded")` implements `Reasoner` (the `reader` turns the
instruction into something with `plan(belief, prefix)`, `goals(belief)` and `objects`: the tabletop parser, or
`manager.grounded.parse_grounded` where perception names the entities; `name` is what every call record says
produced it):

- `perceive`: ``perceiver(obs).facts(keyframe)``, plus what the instruction says exists: each object it names and
  the views do not show is added as an inferred ``type``/``color``/``shape`` fact (an object in a closed drawer is
  still a scene entity the plan can name; where it is stays unknown), the table (fixed furniture) when the
  belief has no type for it, and an inferred type for any entity the percept reports untyped (a container's id is
  its kind).
- `plan`: the reader on the instruction, the plan written for the current belief
  (node ids prefixed ``r<k>.`` once a graph exists, so a revised plan never reuses an executed node's id). A
  replan after a failed projection that would give the same plan again is a `Refusal`.
- `decide`: `manager.rules.decide` on ``perceiver(context.observation)``.
- `verify_goal`: the parsed instruction's goal conditions on a fresh percept and the belief (what the views cannot
  show, e.g. an object in a closed drawer or the opaque bin, is taken from the belief; counts from memory).

Every reply's `CallDetails` has the reasoner's `name` (``"embedded"`` by default), the measured latency and the JSON
it produced as ``raw``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from harnesswam.manager._plan_writer import DRAWERS, Goal
from harnesswam.manager.instructions import parse_instruction
from harnesswam.manager.perception.types import Perceiver, Percept
from harnesswam.manager.reasoners.base import CallDetails, Refusal, Reply
from harnesswam.manager.rules import RuleConfig, decide, nonempty_drawers, relation, verified_presses
from harnesswam.state.facts import EpistemicStatus, ReportedFact
from harnesswam.types import GoalVerdict

if TYPE_CHECKING:
    from harnesswam.manager.context import DecisionContext
    from harnesswam.skills.results import Violation
    from harnesswam.state.task import TaskState
    from harnesswam.types import Decision, Observation

NAME = "embedded"


class EmbeddedReasoner:
    """Perception + parser + rules behind the `Reasoner` protocol (see the module docstring)."""

    name = NAME

    def __init__(
        self,
        perceiver: Perceiver,
        rules: RuleConfig | None = None,
        reader: Callable[[str], Any] = parse_instruction,
        name: str = NAME,
    ) -> None:
        if not callable(perceiver):
            raise TypeError(f"EmbeddedReasoner needs a Perceiver (obs -> Percept), got {perceiver!r}")
        if not callable(reader):
            raise TypeError(f"EmbeddedReasoner needs an instruction reader (text -> parsed | Refusal), got {reader!r}")
        if not isinstance(name, str) or not name:
            raise TypeError(f"EmbeddedReasoner: name must be a non-empty string, got {name!r}")
        self.perceiver = perceiver
        self.rules = rules or RuleConfig()
        self.reader = reader
        self.name = name

    def perceive(self, state: TaskState, obs: Observation, keyframe: str) -> Reply[tuple[ReportedFact, ...]]:
        start = time.perf_counter()
        percept = self._percept(obs)
        facts = tuple(percept.facts(keyframe))
        facts += untyped_entities(facts, percept, state) + instruction_facts(state, percept, self.reader)
        return self._reply(facts, start, [f.to_json() for f in facts])

    def plan(self, state: TaskState, violations: Sequence[Violation] = ()) -> Reply[Any | Refusal]:
        start = time.perf_counter()
        parsed = self.reader(state.instruction)
        if isinstance(parsed, Refusal):
            return self._reply(parsed, start, {"refusal": parsed.reason})
        prefix = f"r{len(state.memory.revisions()) + 2}." if len(state.graph) else ""
        plan = parsed.plan(state.belief, prefix)
        if isinstance(plan, Refusal):
            return self._reply(plan, start, {"refusal": plan.reason})
        plan = _keep_started_variables(plan, state)
        if violations and _same_plan(plan, _last_plan(state)):
            why = "; ".join(v.message for v in violations[:3])
            refusal = Refusal(f"the plan for the instruction does not project ({why}) and the parser has no other")
            return self._reply(refusal, start, {"refusal": refusal.reason})
        return self._reply(plan, start, plan)

    def decide(self, state: TaskState, context: DecisionContext, keyframe: str) -> Reply[Decision]:
        start = time.perf_counter()
        decision = decide(context, self._percept(context.observation), keyframe, self.rules)
        return self._reply(decision, start, decision.to_json())

    def verify_goal(self, state: TaskState, obs: Observation, keyframe: str) -> Reply[GoalVerdict]:
        start = time.perf_counter()
        parsed = self.reader(state.instruction)
        if isinstance(parsed, Refusal):
            verdict = GoalVerdict(False, f"no goal: {parsed.reason}", (keyframe,))
        else:
            verdict = self._verify(state, parsed, self._percept(obs), keyframe)
        raw = {"satisfied": verdict.satisfied, "reason": verdict.reason, "evidence": list(verdict.evidence)}
        return self._reply(verdict, start, raw)

    def _reply(self, value: Any, start: float, raw: Any) -> Reply[Any]:
        details = CallDetails(self.name, time.perf_counter() - start, raw=(json.dumps(raw, sort_keys=True),))
        return Reply(value, details)

    # -- goal verification ----------------------------------------------------------------------------------------

    def _verify(self, state: TaskState, parsed: Any, percept: Percept, kf: str) -> GoalVerdict:
        try:
            goals = parsed.goals(state.belief)
        except ValueError as exc:
            return GoalVerdict(False, f"the goal cannot be stated: {exc}", (kf,))
        failures, evidence = [], [kf]
        for goal in _last_place_per_object(goals, state):
            ok, why, used = self._goal(state, goal, percept)
            evidence += used
            if not ok:
                failures.append(why)
        reason = "; ".join(failures) if failures else f"all {len(goals)} goal condition(s) hold"
        return GoalVerdict(not failures, reason, tuple(dict.fromkeys(evidence)))

    def _goal(self, state: TaskState, goal: Goal, percept: Percept) -> tuple[bool, str, list[str]]:
        cfg, belief = self.rules, state.belief
        if goal.kind == "at":
            obj = state.graph.bindings.get(goal.subject[1:]) if goal.subject.startswith("?") else goal.subject
            place = state.graph.bindings.get(goal.place[1:]) if goal.place.startswith("?") else goal.place
            if obj is None or place is None:
                return False, f"{goal.subject} -> {goal.place}: a variable is unbound", []
            seen = percept.object(obj)
            if seen is not None and seen.confidence >= cfg.min_confidence and max(seen.pixels) >= cfg.min_pixels:
                return seen.location == place, f"{obj} is seen at {seen.location}, not at {place}", []
            fact = belief.get(obj, relation(place, belief.value(place, "type")), place)
            ok = fact is not None and fact.value is True
            return ok, f"{obj} is neither seen nor believed at {place}", list(fact.evidence if ok and fact else ())
        if goal.kind == "closed":  # the one named, or every drawer of the suite
            named = (goal.subject,) if goal.subject else DRAWERS
            still_open = [d for d in named if not _closed(d, percept, state, cfg)]
            return not still_open, f"{', '.join(still_open)} not seen or believed closed", []
        if goal.kind == "open":
            return _is_open(goal.subject, percept, state, cfg), f"{goal.subject} not seen or believed open", []
        presses = verified_presses(state.graph, state.memory, "button")
        if goal.kind == "presses":
            return presses == goal.number, f"{presses} verified presses, {goal.number} asked for", []
        if goal.kind == "presses_per_full":
            n = nonempty_drawers(belief)
            return n is not None and presses == n, f"{presses} verified presses for {n} non-empty drawer(s)", []
        if goal.kind == "count_at":
            word = relation(goal.place, belief.value(goal.place, "type"))
            inside = [f.subject for f in belief.query(predicate=word, object=goal.place) if f.value is True]
            n = sum(1 for o in inside if o.endswith(f"_{goal.shape}"))
            return n == goal.number, f"{n} {goal.shape}(s) believed {word} {goal.place}", []
        return False, f"unknown goal kind {goal.kind!r}", []

    def _percept(self, obs: Observation) -> Percept:
        percept = self.perceiver(obs)
        if not isinstance(percept, Percept):
            raise TypeError(f"the perceiver returned {type(percept).__name__}, not a Percept")
        return percept


def _last_place_per_object(goals: tuple[Goal, ...], state: TaskState) -> list[Goal]:
    """The goals with variables resolved, and per object only its last placement (``?first_moved`` may be an
    object moved before: where it ends up is the goal)."""
    resolve = lambda ref: state.graph.bindings.get(ref[1:], ref) if ref.startswith("?") else ref  # noqa: E731
    out: dict[object, Goal] = {}
    for i, goal in enumerate(goals):
        if goal.kind == "at":
            subject = resolve(goal.subject)
            out.pop(subject, None)
            out[subject] = Goal("at", subject, resolve(goal.place))
        else:
            out[i] = goal
    return list(out.values())


def _closed(drawer: str, percept: Percept, state: TaskState, cfg: RuleConfig) -> bool:
    seen = percept.drawer(drawer)
    if seen is not None and seen.open is not None and seen.confidence >= cfg.min_confidence:
        return not seen.open
    return state.belief.value(drawer, "open") is False


def _is_open(drawer: str, percept: Percept, state: TaskState, cfg: RuleConfig) -> bool:
    seen = percept.drawer(drawer)
    if seen is not None and seen.open is not None and seen.confidence >= cfg.min_confidence:
        return seen.open
    return state.belief.value(drawer, "open") is True


def untyped_entities(facts: tuple[ReportedFact, ...], percept: Percept, state: TaskState) -> tuple[ReportedFact, ...]:
    """Inferred type facts for the entities the percept reports whose type neither its facts nor the belief give
    (a container's id is its kind, drawers are drawers, seen objects objects, the button a button)."""
    typed = {f.subject for f in facts if f.predicate == "type"} | {
        e for e in state.belief.entities() if state.belief.get(e, "type") is not None
    }
    kinds = [(c.id, c.id) for c in percept.containers] + [(d.id, "drawer") for d in percept.drawers]
    kinds += [(o.id, "object") for o in percept.objects] + ([("button", "button")] if percept.button_visible else [])
    return tuple(
        ReportedFact(e, "type", None, kind, EpistemicStatus.INFERRED, 1.0, ())
        for e, kind in dict(kinds).items()
        if e not in typed and kind in ("plate", "bowl", "bin", "drawer", "object", "button")
    )


def instruction_facts(
    state: TaskState, percept: Percept, reader: Callable[[str], Any] = parse_instruction
) -> tuple[ReportedFact, ...]:
    """Inferred type, colour and shape facts for the objects the instruction names that neither the percept nor
    the belief knows (a scene entity whose place is unknown)."""
    parsed = reader(state.instruction)
    if isinstance(parsed, Refusal):
        return ()
    seen = {o.id for o in percept.objects}
    out: list[ReportedFact] = []
    if state.belief.get("table", "type") is None:  # fixed furniture: the free spot a swap puts an object on
        out.append(ReportedFact("table", "type", None, "table", EpistemicStatus.INFERRED, 1.0, ()))
    for obj in parsed.objects:
        if obj in seen or state.belief.get(obj, "type") is not None:
            continue
        color, _, shape = obj.partition("_")
        for predicate, value in (("type", "object"), ("color", color), ("shape", shape)):
            out.append(ReportedFact(obj, predicate, None, value, EpistemicStatus.INFERRED, 1.0, ()))
    return tuple(out)


def _keep_started_variables(plan: dict[str, Any], state: TaskState) -> dict[str, Any]:
    """The plan with the declarations of the variables executed nodes use (a revision must keep them)."""
    declared = {v["name"] for v in plan["variables"]}
    started = {v for nid in state.graph.started() for v in state.graph.node(nid).variables()}
    kept = [v.to_json() for v in state.graph.variables if v.name in started and v.name not in declared]
    return plan | {"variables": [*plan["variables"], *kept]} if kept else plan


def _last_plan(state: TaskState) -> Any:
    calls = state.memory.calls("plan")
    if not calls or not calls[-1].raw:
        return None
    try:
        return json.loads(calls[-1].raw[-1])
    except ValueError:
        return None


def _same_plan(a: Any, b: Any) -> bool:
    """Whether two plans have the same steps and variables (ids aside)."""
    if not isinstance(a, dict) or not isinstance(b, dict):
        return False
    steps = lambda p: [(n.get("op"), n.get("args")) for n in p.get("nodes", [])]  # noqa: E731
    return steps(a) == steps(b) and a.get("variables") == b.get("variables")
