"""The executable-space projection Pi (paper eq. projection): raw plan x scene x P_W -> CompiledPlan | Infeasible.

Deterministic, in four stages; each stage returns `Infeasible` with every violation it found before the next
stage runs:

1. *Structure*: the document validates against ``harnesswam.plan/v1``; ids are unique; every dependency
   exists; the dependencies are acyclic (`INPUT_CODES`).
2. *Normalization*: operator expressions and entity mentions go through the lexicon (repairs
   ``normalize_operator``, ``resolve_alias``); unknown and ambiguous names are violations.
3. *Typing and expansion*: kinds, argument roles, entity traits, variable declarations, conditions, membership
   in P_W; composites expand into primitives (repair ``expand_composite``).
4. *Simulation* (`harnesswam.skills.projection`): the nodes run symbolically in a topological order that
   prefers, in plan order, ready nodes whose preconditions hold, checking preconditions and the single-arm
   holding state, inserting the safe repairs, adding the edges that make the simulated motor order binding (so
   every topological order of the result is valid), and rendering each motor node's canonical WAM prompt.

`compile_plan` never raises on plan input: a malformed document is `Infeasible` with an input code (the CLI
turns those into exit code 2). Only a bad capability profile (a user's configuration) raises `UserError`.
Variables: a motor node may use ``?v`` when the scene binds v, or when a cognitive node that can bind
(observe, search, bind) mentions ``?v`` and is an ancestor of the motor node; its prompt is then None until
re-projection after the binding.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pydantic import ValidationError

from harnesswam.errors import UserError
from harnesswam.skills.capabilities import CapabilityProfile
from harnesswam.skills.normalize import normalize_nodes
from harnesswam.skills.ontology import binds, ontology
from harnesswam.skills.projection import Work, project
from harnesswam.skills.results import CompiledPlan, Infeasible, Violation, ViolationCode
from harnesswam.skills.scene import SceneState
from harnesswam.skills.schema import PlanModel, first_error
from harnesswam.state.graph import PLAN_FORMAT, Node, NodeStatus, TaskGraph

V = ViolationCode


def compile_plan(plan: Any, scene: SceneState, profile: CapabilityProfile | None = None) -> CompiledPlan | Infeasible:
    """Project a raw plan (a JSON-like value) onto the executable space of `profile` in `scene`."""
    profile = profile or CapabilityProfile.scripted_tabletop()
    check_profile(profile)
    return _compile(plan, scene, profile, fixed={}, binders={})


def reproject(
    graph: TaskGraph, scene: SceneState, profile: CapabilityProfile | None = None
) -> CompiledPlan | Infeasible:
    """Re-project the pending suffix of a `TaskGraph` against the current scene; started nodes stay untouched.

    `scene` is the current state (after the executed prefix); the graph's bindings join the scene's. The
    result lists the started nodes first, unchanged, then the compiled suffix, so that
    ``graph.replace_suffix(result.nodes, result.variables)`` (or `TaskState.revise`) applies it.
    """
    profile = profile or CapabilityProfile.scripted_tabletop()
    check_profile(profile)
    started = set(graph.started())
    fixed = {n.id: n for n in graph.nodes if n.id in started}
    binders = {
        n.id: set(n.variables()) for n in fixed.values() if graph.status(n.id) is NodeStatus.RUNNING and binds(n.op)
    }
    pending = [n.to_json() for n in graph.nodes if n.id not in started]
    merged = SceneState(scene.entities, scene.relations, scene.holding, {**scene.bindings, **graph.bindings})
    if not pending:
        return _finish(CompiledPlan(graph.instruction, profile.name, graph.variables, ()), fixed)
    variables = [v.to_json() for v in graph.variables]
    doc = {"format": PLAN_FORMAT, "instruction": graph.instruction, "variables": variables, "nodes": pending}
    result = _compile(doc, merged, profile, fixed=fixed, binders=binders)
    return _finish(result, fixed) if isinstance(result, CompiledPlan) else result


def check_profile(profile: CapabilityProfile) -> None:
    """Every primitive of a profile must be in the ontology and its template may use only its roles."""
    o = ontology()
    for name, cap in profile.primitives.items():
        prim = o.primitive(name)
        if prim is None:
            raise UserError(f"capability profile {profile.name!r}: {name!r} is not a primitive of the ontology")
        extra = set(cap.roles) - set(prim.roles) - {"relation"}
        if extra:
            raise UserError(
                f"capability profile {profile.name!r}: template of {name!r} uses unknown roles "
                f"{sorted(extra)}; {name} has {list(prim.roles)}"
            )


def _compile(
    plan: Any, scene: SceneState, profile: CapabilityProfile, fixed: Mapping[str, Node], binders: Mapping[str, set[str]]
) -> CompiledPlan | Infeasible:
    instruction = plan.get("instruction", "") if isinstance(plan, dict) else ""
    instruction = instruction if isinstance(instruction, str) else ""
    try:
        model = PlanModel.model_validate(plan)
    except ValidationError as exc:
        return Infeasible(
            (Violation(V.INVALID_STRUCTURE, _error_node(plan, exc), first_error(exc)),), instruction, profile.name
        )
    violations = _structure(model, fixed)
    if violations:
        return Infeasible(tuple(violations), model.instruction, profile.name)
    works, repairs, violations = normalize_nodes(model, scene, profile)
    if violations:
        return Infeasible(tuple(violations), model.instruction, profile.name)
    return project(model, works, repairs, scene, profile, fixed=fixed, binders=binders)


def _error_node(plan: Any, exc: ValidationError) -> str | None:
    loc = exc.errors(include_url=False)[0]["loc"]
    if len(loc) >= 2 and loc[0] == "nodes" and isinstance(loc[1], int):
        try:
            nid = plan["nodes"][loc[1]].get("id")
        except (AttributeError, KeyError, IndexError, TypeError):
            return None
        return nid if isinstance(nid, str) and len(nid) <= 128 else None
    return None


def _structure(model: PlanModel, fixed: Mapping[str, Node]) -> list[Violation]:
    out: list[Violation] = []
    seen: set[str] = set(fixed)
    for n in model.nodes:
        if n.id in seen:
            out.append(Violation(V.DUPLICATE_NODE, n.id, f"node id {n.id!r} is used more than once"))
        seen.add(n.id)
    names = [v.name for v in model.variables]
    dup_vars = sorted({x for x in names if names.count(x) > 1}) if len(names) != len(set(names)) else []
    if dup_vars:
        out.append(Violation(V.INVALID_STRUCTURE, None, f"variables: {dup_vars} declared more than once"))
    if out:
        return out
    for n in model.nodes:
        for d in n.deps:
            if d not in seen:
                out.append(Violation(V.MISSING_DEPENDENCY, n.id, f"node {n.id!r} depends on {d!r}, which is no node"))
    if out:
        return out
    cycle = find_cycle({n.id: [d for d in n.deps if d not in fixed] for n in model.nodes})
    if cycle:
        path = " -> ".join(cycle)
        out.append(Violation(V.CYCLE, cycle[0], f"the dependencies form a cycle (a -> b: a depends on b): {path}"))
    return out


def find_cycle(deps: Mapping[str, list[str]]) -> list[str] | None:
    """One dependency cycle as a closed path [a, b, ..., a], or None (iterative, O(V + E))."""
    color: dict[str, int] = dict.fromkeys(deps, 0)  # 0 new, 1 on the stack, 2 done
    for root in deps:
        if color[root]:
            continue
        stack: list[tuple[str, int]] = [(root, 0)]
        color[root] = 1
        while stack:
            nid, i = stack[-1]
            if i < len(deps[nid]):
                stack[-1] = (nid, i + 1)
                nxt = deps[nid][i]
                if color[nxt] == 1:
                    path = [s for s, _ in stack]
                    return [*path[path.index(nxt) :], nxt]
                if color[nxt] == 0:
                    color[nxt] = 1
                    stack.append((nxt, 0))
            else:
                color[nid] = 2
                stack.pop()
    return None


def _finish(plan: CompiledPlan, fixed: Mapping[str, Node]) -> CompiledPlan:
    kept = tuple(fixed.values())
    return CompiledPlan(
        plan.instruction, plan.profile, plan.variables, kept + plan.nodes, plan.repairs, plan.assumptions
    )


__all__ = ["Work", "check_profile", "compile_plan", "find_cycle", "reproject"]
