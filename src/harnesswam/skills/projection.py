"""Stage 4 of the projection: symbolic simulation in execution order, safe repairs and canonical prompts.

Order: repeatedly, among the pending nodes whose dependencies are done, the first (in plan order) whose
preconditions hold in the simulated world (or whose effect already holds, a no-op to drop); only when none does,
the first ready node, whose repairs are then tried and whose violation is reported. Each motor node first gets
the repairs it admits (drop a no-op open/close/pick; insert ``open(d)`` before reaching into a closed drawer with
a free gripper, or before the pick that preceded placing into it; insert ``pick(x)`` before a step that needs x
held while the gripper is free), then every precondition (the primitive's and the node's own) is evaluated:
false is a violation and stops the simulation; unknown is recorded as an assumption; true relies on the node
that last set the fact, and a missing edge from that node is added (``insert_dependency``). Then the effects
apply; a declared effect that is false afterwards is an ``effect_conflict``. Cognitive nodes do not change the
world (their effects are belief updates); their preconditions are checked like any other.

The arm is single: motor nodes run one at a time, so the simulated order is made binding. Each motor node gets
an edge from the previous motor node, and a cognitive node with preconditions sits between the motor nodes it
was simulated between (edges from the previous motor node and to the next), each recorded as an
``insert_dependency`` repair ("serialize single-arm motor order"). Hence every topological order of the compiled
graph runs the motor nodes in the simulated order and is valid. The compiled nodes are listed in that order.
"""

from __future__ import annotations

import heapq
from collections.abc import Mapping
from typing import Any

from harnesswam.skills.capabilities import CapabilityProfile, fill_template
from harnesswam.skills.conditions import Literal
from harnesswam.skills.normalize import Work, unique_id
from harnesswam.skills.ontology import EntityType, binds, ontology, relation_for
from harnesswam.skills.results import (
    Assumption,
    CompiledPlan,
    Infeasible,
    Repair,
    RepairKind,
    Violation,
    ViolationCode,
)
from harnesswam.skills.scene import SceneState
from harnesswam.skills.schema import PlanModel
from harnesswam.skills.world import World
from harnesswam.state.graph import Node, Variable, is_ancestor

V, R = ViolationCode, RepairKind
_HOLDING_PREDICATES = frozenset({"holding", "free_gripper"})
_SCAN = 64  # how many ready nodes (in plan order) the order looks through for one that can run
_FIXED_PREDICATES = frozenset({"in", "on", "at", "count"})  # facts no repair of the compiler makes true


class _Stop(Exception):
    """Raised inside the simulation when a node's preconditions fail."""


def project(
    model: PlanModel,
    works: list[Work],
    repairs: list[Repair],
    scene: SceneState,
    profile: CapabilityProfile,
    fixed: Mapping[str, Any],
    binders: Mapping[str, set[str]],
) -> CompiledPlan | Infeasible:
    """Simulate the normalized works and build the compiled plan, or the verdict of the first failure."""
    var_types = {v.name: EntityType(v.type) for v in model.variables}
    bound = {k: v for k, v in scene.bound().items() if k in var_types}
    world = World.from_scene(scene, {k: t for k, t in var_types.items() if k not in bound})
    sim = _Sim(world, profile, bound, works, fixed, binders, repairs)
    try:
        sim.run()
    except _Stop:
        return Infeasible(tuple(sim.violations), model.instruction, profile.name)
    kept = [w for w in sim.works.values() if w.id not in sim.dropped]
    nodes = tuple(_compiled(w) for w in sorted(kept, key=lambda w: sim.topo[w.id]))
    variables = tuple(Variable(v.name, v.type, v.description) for v in model.variables)
    return CompiledPlan(model.instruction, profile.name, variables, nodes, tuple(sim.repairs), tuple(sim.assumptions))


def _compiled(w: Work) -> Node:
    return Node.prechecked(
        id=w.id,
        op=w.op,
        args=w.args,
        deps=tuple(w.deps),
        kind=w.kind,
        pre=tuple(str(x) for x in w.pre),
        eff=tuple(str(x) for x in w.eff),
        term=w.term,
        rec=w.rec,
        required=w.required,
        prompt=w.prompt,
        budget=w.budget,
        origin=w.origin,
    )


class _Sim:
    def __init__(
        self,
        world: World,
        profile: CapabilityProfile,
        bound: Mapping[str, str],
        works: list[Work],
        fixed: Mapping[str, Any],
        binders: Mapping[str, set[str]],
        repairs: list[Repair],
    ) -> None:
        self.world, self.profile, self.bound, self.fixed = world, profile, dict(bound), fixed
        self.subst = {f"?{k}": v for k, v in bound.items()}
        self.works: dict[str, Work] = {w.id: w for w in works}
        self.ids = set(self.works) | set(fixed)
        self.external_binds = set().union(*binders.values()) if binders else set()
        self.repairs, self.violations = list(repairs), []
        self.assumptions: list[Assumption] = []
        self.dropped: dict[str, list[str]] = {}
        self.topo: dict[str, float] = {}  # simulated order (an inserted-before node gets a fraction below)
        self.last_motor: Work | None = None  # the previous motor node in the simulated order
        self.pinned: list[Work] = []  # cognitive nodes with preconditions simulated since last_motor
        self.binds_above: dict[str, frozenset[str]] = {}
        self.prompts: dict[tuple[str, tuple[tuple[str, str], ...]], str] = {}  # render cache of this compile
        self.slots: dict[tuple[int, int], int] = {}  # nodes inserted so far before each plan/expansion node
        self.instances: dict[tuple[str, tuple[tuple[str, str], ...]], Any] = {}  # instantiated primitives
        self.uses_variables = bool(
            world.var_types
            or bound
            or self.external_binds
            or any(v.startswith("?") for w in works for v in w.args.values())
        )

    # -- order ----------------------------------------------------------------------------------------------------

    def run(self) -> None:
        indeg = {w.id: 0 for w in self.works.values()}
        dependents: dict[str, list[str]] = {nid: [] for nid in indeg}
        for w in self.works.values():
            for d in w.deps:
                if d in indeg:
                    indeg[w.id] += 1
                    dependents[d].append(w.id)
        heap = [(w.pos, w.id) for w in self.works.values() if indeg[w.id] == 0]
        heapq.heapify(heap)
        while heap:
            nid = self._choose(heap)
            self.step(self.works[nid], allow_repairs=True)
            for m in dependents[nid]:
                indeg[m] -= 1
                if indeg[m] == 0:
                    heapq.heappush(heap, (self.works[m].pos, m))

    def _choose(self, heap: list[tuple[tuple[int, int, int], str]]) -> str:
        """Pop the first ready node (plan order) that can run as it stands; else the first ready node."""
        if len(heap) == 1:
            return heapq.heappop(heap)[1]
        skipped = []
        while heap and len(skipped) < _SCAN:
            item = heapq.heappop(heap)
            if self._runnable(self.works[item[1]]):
                break
            skipped.append(item)
        else:  # none of the first _SCAN ready nodes can run as it stands
            item = skipped.pop(0)
        for x in skipped:
            heapq.heappush(heap, x)
        return item[1]

    def _runnable(self, w: Work) -> bool:
        """Whether no precondition of w is known false now (a no-op to drop also counts)."""
        pre = [x.substitute(self.subst) for x in w.pre] if w.pre else []
        if w.kind == "motor":
            args = {k: self.subst.get(v, v) for k, v in w.args.items()} if self.subst else w.args
            if self._is_noop(w, args) is not None:
                return True
            pre += self._instantiate(w.op, args)[0]
        return all(self.world.evaluate(x) is not False for x in pre)

    # -- one node -------------------------------------------------------------------------------------------------

    def step(self, w: Work, allow_repairs: bool) -> None:
        try:
            self._step(w, allow_repairs)
        finally:
            self.topo[w.id] = len(self.topo)  # after any nodes inserted before w, which are its ancestors

    def _step(self, w: Work, allow_repairs: bool) -> None:
        w.deps = self._redirect(w.deps) if self.dropped else w.deps
        above = self._binders_above(w) if self.uses_variables else frozenset()
        if w.kind == "cognitive":
            self._check(w, [x.substitute(self.subst) for x in w.pre])
            if w.pre:
                self._serialize(w, pin=True)
            return
        if self.uses_variables:
            self._check_variables(w, above)
        args = {k: self.subst.get(v, v) for k, v in w.args.items()} if self.subst else w.args
        if allow_repairs and self._noop(w, args):
            return
        if allow_repairs and w.pre:
            self._check_placements(w)
        if allow_repairs:
            self._insert_missing(w, args)
        pre, eff, term, rec = self._instantiate(w.op, args)
        self._check(w, [*pre, *(x.substitute(self.subst) for x in w.pre)] if w.pre else pre)
        self._serialize(w, pin=False)
        for lit in eff:
            self.world.apply(lit, w.id)
        if w.eff:
            self._declared_effects(w)
        w.prompt = self._prompt(w, args)
        w.term = w.term or term
        w.rec = w.rec or rec

    def _serialize(self, w: Work, pin: bool) -> None:
        """Make the simulated order binding: edges from the previous motor node (and pinned cognitive nodes)."""
        sources = [self.last_motor] if self.last_motor is not None else []
        if not pin:
            sources += self.pinned
        for src in sources:
            if src.id not in w.deps and not self._is_ancestor(src.id, w):
                w.deps.append(src.id)
                self.repairs.append(
                    Repair(
                        R.INSERT_DEPENDENCY,
                        w.id,
                        f"serialize single-arm motor order: {w.id} runs after {src.id} as simulated; "
                        f"added the edge {src.id} -> {w.id}",
                    )
                )
        if pin:
            self.pinned.append(w)
        else:
            self.last_motor, self.pinned = w, []

    def _binders_above(self, w: Work) -> frozenset[str]:
        above: set[str] = set(self.external_binds)
        for d in w.deps:
            above |= self.binds_above.get(d, frozenset())
            dw = self.works.get(d)
            if dw is not None and dw.kind == "cognitive" and binds(dw.op):
                above |= {a[1:] for a in dw.args.values() if a.startswith("?")}
        self.binds_above[w.id] = frozenset(above)
        return self.binds_above[w.id]

    def _instantiate(self, op: str, args: Mapping[str, str]) -> tuple[list[Literal], list[Literal], str, str]:
        """The primitive's pre, eff, term and rec for these arguments (cached within one compile)."""
        key = (op, tuple(sorted(args.items())))
        if key not in self.instances:
            prim = ontology().primitives[op]
            target = args.get("target", "")
            relation = relation_for(self.world.types[target]) if target in self.world.types else None
            term = fill_template(prim.term, {**args, "relation": relation or "at"})
            self.instances[key] = (
                [x.substitute(args) for x in prim.pre],
                [x.substitute(args) for x in prim.eff],
                term,
                prim.rec,
            )
        return self.instances[key]

    def _redirect(self, deps: list[str]) -> list[str]:
        out: list[str] = []
        for d in deps:
            for x in self.dropped.get(d, [d]):
                if x not in out:
                    out.append(x)
        return out

    def _check_variables(self, w: Work, above: set[str]) -> None:
        for role, value in w.args.items():
            var = value[1:] if value.startswith("?") else None
            if var is not None and var not in self.bound and var not in above:
                self._fail(
                    V.UNBOUND_VARIABLE,
                    w,
                    f"{w.op}.{role} uses {value}, which the scene does not bind and "
                    "no earlier cognitive node (observe, search, bind) on which it depends mentions",
                )

    def _check(self, w: Work, pre: list[Literal]) -> None:
        failed = []
        for lit in pre:
            value = self.world.evaluate(lit)
            if value is False:
                code = V.HOLDING_CONFLICT if lit.predicate in _HOLDING_PREDICATES else V.PRECONDITION_VIOLATED
                failed.append(Violation(code, w.id, f"{w.op}({_show(w.args)}) needs {lit}, but {self._why(lit)}"))
            elif value is None:
                self.assumptions.append(
                    Assumption(w.id, str(lit), f"{lit} is unknown in the scene state; assumed to hold")
                )
            else:
                self._depend(w, lit)
        if failed:
            self.violations.extend(failed)
            raise _Stop

    def _check_placements(self, w: Work) -> None:
        """Declared in/on/at/count preconditions known false fail before any repair (no repair moves objects)."""
        pre = [x.substitute(self.subst) for x in w.pre if not x.negated and x.predicate in _FIXED_PREDICATES]
        if any(self.world.evaluate(x) is False for x in pre):
            self._check(w, pre)

    def _depend(self, w: Work, lit: Literal) -> None:
        for key in self.world.keys(lit):
            src = self.world.provenance.get(key)
            if src is None or src == w.id or src in w.deps or self._is_ancestor(src, w):
                continue
            w.deps.append(src)
            self.repairs.append(
                Repair(
                    R.INSERT_DEPENDENCY,
                    w.id,
                    f"{w.id} needs {lit}, which {src} establishes; added the edge {src} -> {w.id}",
                )
            )

    def _is_ancestor(self, a: str, w: Work) -> bool:
        floor = self.topo.get(a, -1)
        works, topo = self.works, self.topo
        return is_ancestor(
            a, w.deps, lambda d: works[d].deps if d in works else None, lambda d: topo.get(d, -1) < floor
        )

    def _declared_effects(self, w: Work) -> None:
        for lit in w.eff:
            lit = lit.substitute(self.subst)
            if self.world.evaluate(lit) is False:
                self._fail(
                    V.EFFECT_CONFLICT,
                    w,
                    f"{w.op}({_show(w.args)}) is declared to make {lit} true, but after it {self._why(lit)}",
                )
            self.world.apply(lit, w.id)

    def _fail(self, code: ViolationCode, w: Work, message: str) -> None:
        self.violations.append(Violation(code, w.id, message))
        raise _Stop

    # -- repairs --------------------------------------------------------------------------------------------------

    def _noop(self, w: Work, args: Mapping[str, str]) -> bool:
        why = self._is_noop(w, args)
        if why is None:
            return False
        self.dropped[w.id] = list(w.deps)
        self.repairs.append(Repair(R.DROP_NOOP, w.id, f"{w.op}({_show(args)}) dropped: {why}"))
        return True

    def _is_noop(self, w: Work, args: Mapping[str, str]) -> str | None:
        """Why w changes nothing (its effect already holds), or None."""
        if w.eff:
            return None
        if w.op == "pick" and self.world.holding is not None and self.world.holding == args.get("object"):
            return f"{args['object']} is already held"
        if w.op not in ("open", "close") or args["target"].startswith("?"):
            return None
        state = self.world.opened.get(args["target"])
        if state is None or state != (w.op == "open"):
            return None
        return f"{args['target']} is already {'open' if state else 'closed'}"

    def _insert_missing(self, w: Work, args: Mapping[str, str]) -> None:
        prim = ontology().primitives[w.op]
        needs_held = any(x.predicate == "holding" and not x.negated and x.args == ("object",) for x in prim.pre)
        obj = args.get("object")
        if needs_held and obj and self.world.evaluate(Literal("holding", (obj,))) is False:
            if self.world.holding is None and self.profile.supports("pick") and w.op not in ("pick", "release"):
                self._insert_open_for(w, obj)
                if "target" in args:
                    self._insert_open_for(w, args["target"])
                if self.world.accessible(obj) is not False:
                    self._insert(w, "pick", {"object": obj}, R.INSERT_PICK, f"{w.op} needs {obj} held")
            return
        for x in prim.pre:
            if x.predicate == "accessible" and not x.negated and self.world.holding is None:
                self._insert_open_for(w, args[x.args[0]])
            elif x.predicate == "accessible" and not x.negated and needs_held:
                self._open_before_pick(w, args[x.args[0]])

    def _open_before_pick(self, w: Work, entity: str) -> None:
        """w reaches into the closed drawer d with the gripper full: open d before the pick just before w."""
        pick, drawer = self.last_motor, self.world.blocking_drawer(entity)
        if drawer is None or pick is None or self.pinned or not self.profile.supports("open"):
            return
        if pick.op != "pick" or pick.pos[2] != 0 or self.world.holding != pick.args.get("object"):
            return  # only right after a plan's own pick: then nothing ran between, the hand was free before it
        slot = self.slots[pick.pos[:2]] = self.slots.get(pick.pos[:2], 0) + 1
        new = Work(
            unique_id(f"{pick.id}.open", self.ids),
            "open",
            "motor",
            {"target": drawer},
            list(pick.deps),
            required=pick.required,
            origin=f"repair:{R.INSERT_OPEN.value}",
            pos=(pick.pos[0], pick.pos[1], -100 + slot),
        )
        self.works[new.id] = new
        _, eff, new.term, new.rec = self._instantiate("open", new.args)
        for lit in eff:
            self.world.apply(lit, new.id)  # the drawer was closed and the hand free when the pick began
        new.prompt = self._prompt(new, new.args)
        self.topo[new.id] = self.topo[pick.id] - 0.5
        pick.deps.append(new.id)
        self.repairs.append(
            Repair(
                R.INSERT_OPEN,
                new.id,
                f"inserted open(target={drawer}) before {pick.id}: {w.id} puts {pick.args['object']} into the "
                f"closed {drawer}, and the gripper is free only before {pick.id}",
            )
        )

    def _insert_open_for(self, w: Work, entity: str) -> None:
        drawer = self.world.blocking_drawer(entity)
        if drawer is not None and self.profile.supports("open") and not (w.op == "close" and entity == drawer):
            self._insert(
                w,
                "open",
                {"target": drawer},
                R.INSERT_OPEN,
                f"{entity} is inside the closed {drawer}" if entity != drawer else f"{drawer} is closed",
            )

    def _insert(self, w: Work, op: str, args: dict[str, str], kind: RepairKind, why: str) -> None:
        slot = self.slots[w.pos[:2]] = self.slots.get(w.pos[:2], 0) + 1
        new = Work(
            unique_id(f"{w.id}.{op}", self.ids),
            op,
            "motor",
            args,
            list(w.deps),
            required=w.required,
            origin=f"repair:{kind.value}",
            pos=(w.pos[0], w.pos[1], -100 + slot),
        )
        self.works[new.id] = new
        self.step(new, allow_repairs=False)
        w.deps.append(new.id)
        self.repairs.append(Repair(kind, new.id, f"inserted {op}({_show(args)}) before {w.id}: {why}"))

    # -- rendering ------------------------------------------------------------------------------------------------

    def _prompt(self, w: Work, args: Mapping[str, str]) -> str | None:
        if any(v.startswith("?") for v in args.values()):
            return None
        cap = self.profile.primitives[w.op]
        values = dict(args)
        if "relation" in cap.roles and "relation" not in values:
            values["relation"] = relation_for(self.world.types[args["target"]]) or "on"
        key = (w.op, tuple(sorted(values.items())))
        if key not in self.prompts:
            self.prompts[key] = self.profile.render_prompt(w.op, values)
        return self.prompts[key]

    def _why(self, lit: Literal) -> str:
        world, a = self.world, lit.args
        match lit.predicate:
            case "holding" | "free_gripper":
                return f"the gripper holds {world.holding}" if world.holding else "the gripper is empty"
            case "open" | "closed" if a[0] in world.opened:
                return f"{a[0]} is {'open' if world.opened[a[0]] else 'closed'}"
            case "open" | "closed":
                return f"{a[0]} is not openable"
            case "accessible":
                blocker = world.blocking_drawer(a[0])
                return f"{a[0]} is inside the closed {blocker}" if blocker and blocker != a[0] else f"{a[0]} is closed"
            case "count":
                return f"{a[0]} has been pressed {world.presses.get(a[0])} time(s)"
            case "in" | "on" | "at":
                loc = world.location.get(a[0])
                where = "held" if world.holding == a[0] else (f"{loc[0]} {loc[1]}" if loc else "elsewhere")
                return f"{a[0]} is {where}"
        return f"{lit} is false in the simulated state"


def _show(args: Mapping[str, str]) -> str:
    return ", ".join(f"{k}={v}" for k, v in sorted(args.items()))
