"""The decision rules of the embedded reasoner: a decision at an event from the progress summary, the event, the
task graph, memory and a fresh `Percept` (paper eq. task_manager_decision, without a model).

`decide(context, percept, keyframe)` checks the active node's expected effect, its primitive's postcondition in
`skills.ontology` with the node's entities substituted, against the percept. In order:

1. No active motor node: observe. A node using an unbound variable, or a `condition_change` event: replan.
2. The percept contradicts the node's precondition (the object to pick is seen somewhere other than where the plan
   takes it from: the binding changed): replan.
3. Every effect literal confirmed by perception (`holding`, `at`/`in`/`on`, `open`, `closed`; a press by the
   button seen with the gripper back up, its count from memory): advance, citing the observed facts.
4. Premature event (progress still rising, node budget left): continue.
5. Visual evidence of failure (the object not in the gripper after a pick, the drawer not open after an open, the
   object not at the target after a place): recover while the node has retries left, else terminate. An effect
   not achieved yet is a failure only once the skill is over (a completion, stall or spent budget) or when the
   percept shows it can no longer come about (`EffectCheck.decisive`: a placed object dropped somewhere else, a
   pick holding another object); at a regression or a periodic call before that, the skill goes on. When the node
   needs an object in the gripper (`holding(X)` in its precondition: place, pour, insert, stack) and the gripper
   no longer holds it, the recovery asks for a revision: a retry would carry nothing, so the suffix is re-planned
   (picking the object up again) after the arm is back at the skill's start.
6. Ambiguous evidence (low confidence, a drawer mid-motion, the object not visible): observe; on a spent node
   budget recover (or terminate when no retry is left).

Counting uses memory: the presses of a button are the completed press nodes on it (`verified_presses`), never the
image. `binding_for` gives the binding the evidence supports for a cognitive node (search, bind), read from the
belief and memory.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from harnesswam.manager._plan_writer import DRAWERS, explored_contents
from harnesswam.manager.context import DecisionContext
from harnesswam.manager.perception.types import FLOOR, GRIPPER, Percept
from harnesswam.skills.conditions import Literal
from harnesswam.skills.ontology import EntityType, ontology, relation_for
from harnesswam.state.belief import SceneBelief
from harnesswam.state.facts import EpistemicStatus, ReportedFact
from harnesswam.state.graph import TaskGraph
from harnesswam.state.memory import TaskMemory
from harnesswam.state.nodes import Node, NodeKind
from harnesswam.types import Decision, DecisionKind, EventKind, Outcome

_OBS, _INF = EpistemicStatus.OBSERVED, EpistemicStatus.INFERRED
_CONTAINERS = frozenset({"bowl", "bin", *DRAWERS})  # places whose relation is "in"
OPAQUE = frozenset({"bin"})  # what is inside cannot be seen


@dataclass(frozen=True)
class RuleConfig:
    """Thresholds of the decision rules."""

    min_confidence: float = 0.6  # a percept record below this is ambiguous
    min_pixels: int = 10  # an object with fewer pixels in both views is barely visible
    max_retries: int = 2  # retries of a node before it is given up (3 attempts in all)
    rising: float = 0.002  # progress slope per control step above which progress is still rising


class Check(enum.StrEnum):
    """What the percept says about one expected effect."""

    CONFIRMED = "confirmed"
    FAILED = "failed"
    AMBIGUOUS = "ambiguous"


@dataclass(frozen=True)
class EffectCheck:
    """The verdict on a node's expected effects, the observed facts it rests on, and why."""

    check: Check
    facts: tuple[ReportedFact, ...]
    reason: str
    decisive: bool = False  # a failure the rest of the skill cannot undo (not just an effect not reached yet)


def relation(place: str, kind: str | None = None) -> str:
    """The spatial word of a place: by its entity type `kind` when known (a percept's label, the belief), else by
    the tabletop suite's ids: "in" a bowl, the bin or a drawer, "on" anything else."""
    if kind is not None:
        return relation_for(EntityType(kind)) or "on"
    return "in" if place in _CONTAINERS else "on"


def _fact(
    s: str, p: str, o: str | None, v: object, conf: float, kf: str, status: EpistemicStatus = _OBS
) -> ReportedFact:
    return ReportedFact(s, p, o, v, status, max(0.0, min(1.0, conf)), (kf,))


def _place_fact(obj: str, location: str, conf: float, kf: str, percept: Percept) -> ReportedFact:
    if location == GRIPPER:
        return _fact(obj, "holding", None, True, conf, kf)
    return _fact(obj, relation(location, percept.type_of(location)), location, True, conf, kf)


def _seen(percept: Percept, obj: str, cfg: RuleConfig) -> bool:
    o = percept.object(obj)
    return o is not None and o.confidence >= cfg.min_confidence and max(o.pixels) >= cfg.min_pixels


def check_literal(lit: Literal, percept: Percept, kf: str, memory_presses: int, cfg: RuleConfig) -> EffectCheck:
    """One effect literal (entities substituted) against the percept."""
    conf, held = percept.holding_confidence, percept.holding
    if (lit.predicate == "holding" and not lit.negated) or lit.predicate == "free_gripper":
        want = lit.args[0] if lit.predicate == "holding" else None
        if conf < cfg.min_confidence:
            return EffectCheck(Check.AMBIGUOUS, (), f"whether the gripper holds anything is unclear ({conf:.2f})")
        if held == want:
            facts = (_fact(want, "holding", None, True, conf, kf),) if want else ()
            return EffectCheck(Check.CONFIRMED, facts, f"the gripper holds {want or 'nothing'}")
        fact = (
            _fact(want, "holding", None, False, conf, kf)
            if want
            else _fact(held or "", "holding", None, True, conf, kf)
        )
        what = f"holds {held}" if held else "is empty"
        other = want is not None and held is not None  # holding something else: no grasp can fix that
        return EffectCheck(Check.FAILED, (fact,), f"the gripper {what}, expected {want or 'nothing'}", other)
    if lit.predicate in ("at", "in", "on") and not lit.negated:
        obj, place = lit.args
        o = percept.object(obj)
        if _seen(percept, obj, cfg):
            assert o is not None
            if o.location == place:
                return EffectCheck(
                    Check.CONFIRMED, (_place_fact(obj, place, o.confidence, kf, percept),), f"{obj} seen at {place}"
                )
            where = (
                "in the gripper"
                if o.location == GRIPPER
                else ("on the floor" if o.location == FLOOR else f"at {o.location}")
            )
            dropped = o.location != GRIPPER  # released somewhere else: the place cannot come about any more
            return EffectCheck(
                Check.FAILED,
                (_place_fact(obj, o.location, o.confidence, kf, percept),),
                f"{obj} is {where}, not at {place}",
                dropped,
            )
        if place in OPAQUE and o is None and held is None and conf >= cfg.min_confidence:
            facts = (_fact(obj, "holding", None, False, conf, kf), _fact(obj, "in", place, True, conf, kf, _INF))
            return EffectCheck(Check.CONFIRMED, facts, f"{obj} released and out of sight: in the opaque {place}")
        return EffectCheck(Check.AMBIGUOUS, (), f"{obj} is not visible (or barely): its place cannot be told")
    if lit.predicate in ("open", "closed") and not lit.negated:
        (drawer,) = lit.args
        d = percept.drawer(drawer)
        if d is None or d.open is None or d.confidence < cfg.min_confidence:
            state = "not seen" if d is None else ("mid-motion" if d.open is None else f"unclear ({d.confidence:.2f})")
            return EffectCheck(Check.AMBIGUOUS, (), f"{drawer} is {state}")
        want = lit.predicate == "open"
        fact = (_fact(drawer, "open", None, d.open, d.confidence, kf),)
        word = "open" if d.open else "closed"
        return EffectCheck(Check.CONFIRMED if d.open == want else Check.FAILED, fact, f"{drawer} is {word}")
    if lit.predicate == "count":
        button = lit.args[0]
        if not percept.button_visible or conf < cfg.min_confidence or held is not None:
            return EffectCheck(Check.AMBIGUOUS, (), f"{button} not seen with the gripper free after the press")
        facts = (
            _fact(button, "visible", None, True, conf, kf),
            ReportedFact(button, "presses", None, memory_presses + 1, _INF, conf, (kf,)),
        )
        return EffectCheck(Check.CONFIRMED, facts, f"{button} pressed; {memory_presses + 1} verified presses")
    return EffectCheck(Check.CONFIRMED, (), f"{lit} is not checked by perception")


def expected_effects(node: Node, graph: TaskGraph) -> tuple[Literal, ...]:
    """The node's primitive postcondition with the node's entities substituted (its own `eff` when given)."""
    prim = ontology().primitive(node.op)
    args = graph.resolved_args(node)
    if prim is None:
        return ()
    return tuple(lit.substitute(args) for lit in prim.eff)


def check_effects(
    node: Node, graph: TaskGraph, memory: TaskMemory, percept: Percept, kf: str, cfg: RuleConfig
) -> EffectCheck:
    """Every expected effect of the node against the percept: confirmed only if each is."""
    target = graph.resolved_args(node).get("target", "")
    presses = verified_presses(graph, memory, target)
    checks = [check_literal(lit, percept, kf, presses, cfg) for lit in expected_effects(node, graph)]
    if not checks:  # an effectless primitive (go_home): the arm state is proprioception; cite the gripper
        if percept.holding_confidence < cfg.min_confidence:
            return EffectCheck(Check.AMBIGUOUS, (), "the gripper state is unclear")
        conf = percept.holding_confidence
        held = percept.holding
        fact = _fact(held, "holding", None, True, conf, kf) if held else _fact("gripper", "empty", None, True, conf, kf)
        return EffectCheck(Check.CONFIRMED, (fact,), f"{node.op} has no visible effect; the gripper state is seen")
    facts = tuple(f for c in checks for f in c.facts)
    for kind in (Check.FAILED, Check.AMBIGUOUS):
        bad = [c.reason for c in checks if c.check is kind]
        if bad:
            decisive = any(c.decisive for c in checks if c.check is kind)
            return EffectCheck(kind, facts, "; ".join(bad), decisive)
    return EffectCheck(Check.CONFIRMED, facts, "; ".join(c.reason for c in checks))


def verified_presses(graph: TaskGraph, memory: TaskMemory, target: str = "button") -> int:
    """Presses of `target` that memory records as completed and verified (the count the image cannot show)."""
    n = 0
    for nid in memory.completed():
        if nid in graph:
            node = graph.node(nid)
            if node.op == "press" and graph.resolved_args(node).get("target") == target:
                n += 1
    return n


def _precondition_moved(node: Node, graph: TaskGraph, percept: Percept, kf: str, cfg: RuleConfig) -> Decision | None:
    """A replan when the object the node picks up is seen elsewhere than the place its precondition names."""
    if node.op != "pick":
        return None
    obj = graph.resolved_args(node).get("object", "")
    pre, _ = graph.resolved_conditions(node)
    for text in pre:
        head, _, rest = text.partition("(")
        parts = [a.strip() for a in rest.rstrip(")").split(",")]
        if head.strip() in ("in", "on") and len(parts) == 2 and parts[0] == obj and _seen(percept, obj, cfg):
            o = percept.object(obj)
            assert o is not None
            if o.location not in (parts[1], GRIPPER):
                fact = _place_fact(obj, o.location, o.confidence, kf, percept)
                why = f"{obj} is seen at {o.location}, not in {parts[1]} where the plan takes it from"
                return Decision(Outcome.UNCERTAIN, DecisionKind.REPLAN, (fact,), revise=True, reason=why)
    return None


def _held_object_lost(node: Node, graph: TaskGraph, percept: Percept, cfg: RuleConfig) -> str | None:
    """The object the node's precondition says is in the gripper (`holding(X)`: place, pour, insert, stack) when
    the percept shows, confidently, that the gripper no longer holds it (dropped on the way, or released beside the
    target); else None."""
    prim = ontology().primitive(node.op)
    if prim is None or percept.holding_confidence < cfg.min_confidence:
        return None
    args = graph.resolved_args(node)
    for lit in prim.pre:
        if lit.predicate == "holding" and not lit.negated:
            obj = lit.substitute(args).args[0]
            if percept.holding != obj:
                return obj
    return None


def decide(context: DecisionContext, percept: Percept, keyframe: str, cfg: RuleConfig | None = None) -> Decision:
    """The decision at `context.event` (see the module docstring)."""
    cfg = cfg or RuleConfig()
    graph, event, execution = context.graph, context.event, context.execution
    node_id = execution.node or event.node_id
    if node_id is None or node_id not in graph:
        return Decision(Outcome.UNCERTAIN, DecisionKind.OBSERVE, reason=f"no active node ({node_id!r}); observing")
    node = graph.node(node_id)
    if node.kind is not NodeKind.MOTOR:
        return Decision(Outcome.UNCERTAIN, DecisionKind.OBSERVE, reason=f"{node_id} is cognitive: acquire evidence")
    if graph.unbound(node):
        why = f"{node_id} uses unbound variable(s) {list(graph.unbound(node))}: the plan must be re-projected"
        return Decision(Outcome.UNCERTAIN, DecisionKind.REPLAN, revise=True, reason=why)
    if event.kind is EventKind.CONDITION_CHANGE:
        why = f"a binding or scene condition changed ({event.detail or 'no detail'}): re-projecting the suffix"
        return Decision(Outcome.UNCERTAIN, DecisionKind.REPLAN, revise=True, reason=why)
    moved = _precondition_moved(node, graph, percept, keyframe, cfg)
    if moved is not None:
        return moved
    result = check_effects(node, graph, context.memory, percept, keyframe, cfg)
    if result.check is Check.CONFIRMED:
        return Decision(Outcome.SUCCESS, DecisionKind.ADVANCE, result.facts, reason=f"{node_id} done: {result.reason}")
    rising = context.progress.progress_trend > cfg.rising
    if rising and execution.node_budget_left > 0 and event.kind is not EventKind.BUDGET_EXHAUSTED:
        why = f"premature {event.kind.value}: progress still rising ({context.progress.progress_trend:.4f}/step)"
        return Decision(Outcome.UNCERTAIN, DecisionKind.CONTINUE, reason=why)
    retry_left = execution.retries < cfg.max_retries
    spent = event.kind is EventKind.BUDGET_EXHAUSTED or execution.node_budget_left == 0
    over = spent or event.kind in (EventKind.LIKELY_COMPLETE, EventKind.STALL)
    if result.check is Check.FAILED and not over and not result.decisive:
        why = f"{event.kind.value} before {node_id} is over, no sign it cannot succeed: {result.reason}"
        return Decision(Outcome.UNCERTAIN, DecisionKind.CONTINUE, reason=why)
    if result.check is Check.FAILED or spent:
        if not retry_left:
            why = f"{node_id} failed after {execution.attempt} attempt(s) ({result.reason}); no feasible plan remains"
            return Decision(Outcome.FAILURE, DecisionKind.TERMINATE, result.facts, reason=why)
        why = f"{node_id} failed: {result.reason}" + ("; node budget spent" if spent else "")
        lost = _held_object_lost(node, graph, percept, cfg)
        if lost is not None:  # a retry of this node cannot succeed: recover, then re-plan the suffix
            why += f"; {lost} is no longer in the gripper, so a retry of {node.op} cannot succeed: re-planning"
            return Decision(Outcome.FAILURE, DecisionKind.RECOVER, result.facts, revise=True, reason=why)
        return Decision(Outcome.FAILURE, DecisionKind.RECOVER, result.facts, reason=why)
    return Decision(Outcome.UNCERTAIN, DecisionKind.OBSERVE, result.facts, reason=f"ambiguous: {result.reason}")


@dataclass(frozen=True)
class Binding:
    """What the evidence supports for a cognitive node: the bindings, why, and the keyframes they rest on."""

    bindings: dict[str, str]
    reason: str
    evidence: tuple[str, ...] = ()


def binding_for(node: Node, graph: TaskGraph, belief: SceneBelief, memory: TaskMemory) -> Binding:
    """The bindings the belief and memory support for a cognitive node's unbound variables (none when nothing
    supports one), with the evidence of the facts they rest on (kept after a drawer closed over them)."""
    out: dict[str, str] = {}
    reasons, evidence = [], []
    for value in node.args.values():
        if not value.startswith("?") or value[1:] in graph.bindings:
            continue
        var = value[1:]
        entity, why = _bind_one(var, node, graph, belief, memory)
        reasons.append(f"?{var}: {why}")
        if entity is not None:
            out[var] = entity
            evidence += [e for f in belief.about(entity) if f.value is True for e in f.evidence]
    return Binding(out, "; ".join(reasons) or "nothing to bind", tuple(dict.fromkeys(evidence)))


def _current(belief: SceneBelief, predicate: str, place: str) -> list[str]:
    return sorted(f.subject for f in belief.query(predicate=predicate, object=place) if f.value is True)


def _bind_one(
    var: str, node: Node, graph: TaskGraph, belief: SceneBelief, memory: TaskMemory
) -> tuple[str | None, str]:
    vtype = graph.variable(var).type
    target, region = node.args.get("target"), node.args.get("region")
    if target and not target.startswith("?") and vtype in ("drawer", "bowl", "bin", "plate"):
        places = [f.object for f in belief.query(subject=target) if f.predicate in ("in", "on") and f.value is True]
        places = [p for p in places if p is not None and (vtype != "drawer" or p in DRAWERS)]
        return (places[0], f"{target} was seen in {places[0]}") if places else (None, f"{target} not seen in a {vtype}")
    if region and not region.startswith("?"):
        word = relation(region, belief.value(region, "type"))
        found = _current(belief, word, region)
        if len(found) == 1:
            return found[0], f"{found[0]} seen {word} {region}"
        return None, f"{'nothing' if not found else 'several objects ' + str(found)} seen {word} {region}"
    contents = explored_contents(belief)
    if var == "empty_drawer":
        empty = [d for d in DRAWERS if d in contents and not contents[d]]
        return (empty[0], f"{empty[0]} was seen open with nothing inside") if empty else (None, "no drawer seen empty")
    if var == "stash_drawer":
        free = [d for d in DRAWERS if not _current(belief, "in", d)]
        return (free[0], f"{free[0]} is believed to hold nothing") if free else (None, "every drawer holds something")
    if var == "first_moved":
        for nid in memory.completed():
            if nid in graph and graph.node(nid).op == "place":
                obj = graph.resolved_args(nid).get("object", "")
                return obj, f"{obj} was the first object placed ({nid})"
        return None, "memory records no completed placement"
    if var == "first_found":
        records = (r for v in graph.variables if v.name.startswith("found_in_") for r in memory.binding_history(v.name))
        found = sorted((r for r in records if r.entity), key=lambda r: r.step)
        return (found[0].entity, f"{found[0].entity} was found first") if found else (None, "nothing found yet")
    return None, f"no rule binds a variable like ?{var}"


def nonempty_drawers(belief: SceneBelief) -> int | None:
    """How many drawers were seen holding something; None until every drawer has been seen open."""
    contents = explored_contents(belief)
    return sum(1 for objs in contents.values() if objs) if len(contents) == len(DRAWERS) else None
