"""Plan-level diagnostics of the executable-space projection (the paper's plan-quality table).

A proposed plan is scored against a reference decomposition (raw-plan format, fully bound, canonical) at three
stages:

- ``raw``: the plan as proposed.
- ``normalized``: operator expressions mapped to canonical ops and entity mentions to scene ids where the alias
  is safe (`harnesswam.skills.lexicon`); nothing else changes.
- ``projected``: the output of the full projection Pi when it is executable; when Pi returns Infeasible the
  stage keeps the normalized plan (projection could not improve it).

Metrics, each in [0, 1] for one plan (tables report means over plans, in percent):

- *syntax* (0/1): the plan is a well-formed ``harnesswam.plan/v1`` document (schema, unique ids, existing
  dependencies, acyclic) whose every node uses the WAM interface vocabulary: a motor op of the capability
  profile P_W or a cognitive op, the matching kind, exactly the op's required argument roles (``relation`` is
  allowed on place) and argument values that are entity ids or declared ``?variables``.
- *dependencies*: nodes are aligned to reference nodes by a longest common subsequence of ops (in list order);
  the fraction of reference edges (u before v) whose aligned plan nodes are both present with u an ancestor of v
  (transitively). 0 when the plan's graph is malformed; 1 when the reference has no edges. The projection adds
  only edges that preconditions imply, so a pure ordering preference of the reference counts only when the plan
  states it.
- *binding*: the fraction of reference motor-node argument slots (role, entity; ``relation`` excluded) that the
  aligned plan node fills with the same entity (variables resolved through the scene's bindings).
- *executability* (0/1): Pi accepts the plan with no repair at all, i.e. it runs as it stands.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from pydantic import ValidationError

from harnesswam.errors import UserError
from harnesswam.skills.capabilities import CapabilityProfile
from harnesswam.skills.compiler import compile_plan, find_cycle
from harnesswam.skills.composites import COMPOSITES
from harnesswam.skills.lexicon import Resolution, normalize_operator, resolve_entity
from harnesswam.skills.ontology import ontology
from harnesswam.skills.results import CompiledPlan
from harnesswam.skills.scene import SceneState
from harnesswam.skills.schema import PlanModel, first_error
from harnesswam.state.graph import is_ancestor

STAGES = ("raw", "normalized", "projected")
METRICS = ("syntax", "dependencies", "binding", "executability")
_ID = frozenset("abcdefghijklmnopqrstuvwxyz0123456789_")


@dataclass(frozen=True)
class StageScores:
    """The four metrics of one plan (or their means over plans) at one stage."""

    syntax: float
    dependencies: float
    binding: float
    executability: float

    def to_json(self) -> dict[str, float]:
        return {m: getattr(self, m) for m in METRICS}


@dataclass(frozen=True)
class PlanDiagnostics:
    """Scores of one plan at the three stages."""

    raw: StageScores
    normalized: StageScores
    projected: StageScores

    def to_json(self) -> dict[str, Any]:
        return {s: getattr(self, s).to_json() for s in STAGES}


def normalize_plan(plan: Any, scene: SceneState) -> Any:
    """The normalized stage: canonical ops and safe entity ids; everything else untouched (never raises)."""
    if not isinstance(plan, Mapping) or not isinstance(plan.get("nodes"), list):
        return plan
    out = copy.deepcopy(dict(plan))
    for n in out["nodes"]:
        if not isinstance(n, dict):
            continue
        if isinstance(n.get("op"), str):
            n["op"] = normalize_operator(n["op"]) or n["op"]
        if isinstance(n.get("args"), dict):
            n["args"] = {r: _alias(v, scene) for r, v in n["args"].items()}
    return out


def _alias(value: Any, scene: SceneState) -> Any:
    if not isinstance(value, str) or value.startswith("?"):
        return value
    match = resolve_entity(value, scene)
    return match.entity if match.status in (Resolution.EXACT, Resolution.ALIAS) else value


def diagnose(plan: Any, reference: Any, scene: SceneState, profile: CapabilityProfile | None = None) -> PlanDiagnostics:
    """Score a proposed plan against a reference decomposition at the raw, normalized and projected stages."""
    profile = profile or CapabilityProfile.scripted_tabletop()
    ref = check_reference(reference, profile)
    normalized = normalize_plan(plan, scene)
    result = compile_plan(plan, scene, profile)
    projected = result.to_plan() if isinstance(result, CompiledPlan) else normalized
    return PlanDiagnostics(*(score(p, ref, scene, profile) for p in (plan, normalized, projected)))


def check_reference(reference: Any, profile: CapabilityProfile) -> PlanModel:
    """A reference decomposition: a well-formed plan of canonical ops with no variables; else UserError."""
    try:
        ref = PlanModel.model_validate(reference)
    except ValidationError as exc:
        raise UserError(f"reference: {first_error(exc)}") from None
    problem = _graph_problem(ref)
    if problem is not None:
        raise UserError(f"reference: {problem}")
    for n in ref.nodes:
        if not _node_syntax(n, ref, profile) or any(v.startswith("?") for v in n.args.values()):
            raise UserError(f"reference: node {n.id!r} ({n.op}) is not a canonical, fully bound {n.kind} node")
    return ref


def score(plan: Any, ref: PlanModel, scene: SceneState, profile: CapabilityProfile) -> StageScores:
    """The four metrics of one stage's plan."""
    model = _model(plan)
    wellformed = model is not None and _graph_ok(model)
    syntax = float(wellformed and all(_node_syntax(n, model, profile) for n in model.nodes))
    if not wellformed:
        deps = 0.0
        binding = _binding(_align(_ops_of(plan), [n.op for n in ref.nodes]), _nodes_of(plan), ref, scene)
    else:
        pairs = _align([n.op for n in model.nodes], [n.op for n in ref.nodes])
        deps = _dependencies(pairs, model, ref)
        binding = _binding(pairs, [n.model_dump() for n in model.nodes], ref, scene)
    result = compile_plan(plan, scene, profile)
    executable = float(isinstance(result, CompiledPlan) and not result.repairs)
    return StageScores(syntax, deps, binding, executable)


def aggregate(items: Iterable[PlanDiagnostics]) -> dict[str, StageScores]:
    """Mean scores per stage over plans (0..1)."""
    items = list(items)
    if not items:
        return {s: StageScores(0.0, 0.0, 0.0, 0.0) for s in STAGES}
    return {
        s: StageScores(*(sum(getattr(getattr(d, s), m) for d in items) / len(items) for m in METRICS)) for s in STAGES
    }


def to_markdown(table: Mapping[str, StageScores]) -> str:
    """The plan-quality table in percent, as in the paper."""
    rows = ["| Plan representation | Syntax | Dependencies | Binding | Executability |", "|---|---|---|---|---|"]
    names = {"raw": "Raw plan", "normalized": "+ normalization and aliasing", "projected": "+ executable projection"}
    for s in STAGES:
        v = table[s]
        rows.append(f"| {names[s]} | " + " | ".join(f"{100 * getattr(v, m):.1f}" for m in METRICS) + " |")
    return "\n".join(rows)


def _model(plan: Any) -> PlanModel | None:
    try:
        return PlanModel.model_validate(plan)
    except ValidationError:
        return None


def _graph_ok(model: PlanModel) -> bool:
    return _graph_problem(model) is None


def _graph_problem(model: PlanModel) -> str | None:
    """What makes the plan's graph malformed (the first duplicate id, missing dependency or cycle), or None."""
    seen: set[str] = set()
    for n in model.nodes:
        if n.id in seen:
            return f"node id {n.id!r} is used more than once"
        seen.add(n.id)
    for n in model.nodes:
        missing = next((d for d in n.deps if d not in seen), None)
        if missing is not None:
            return f"node {n.id!r} depends on {missing!r}, which is no node"
    cycle = find_cycle({n.id: list(n.deps) for n in model.nodes})
    if cycle is not None:
        return f"the dependencies form a cycle at node {cycle[0]!r}: {' -> '.join(cycle)}"
    return None


def _node_syntax(n: Any, model: PlanModel, profile: CapabilityProfile) -> bool:
    o = ontology()
    if n.kind == "motor":
        if not profile.supports(n.op):
            return False
        roles = set(o.primitives[n.op].roles)
        allowed = roles | ({"relation"} if n.op == "place" else set())
    else:
        if n.op not in o.cognitive:
            return False
        roles, allowed = set(), set(o.cognitive[n.op].roles)
    declared = {v.name for v in model.variables}
    values_ok = all(
        v[1:] in declared if v.startswith("?") else (r == "relation" or set(v) <= _ID) for r, v in n.args.items()
    )
    return roles <= set(n.args) <= allowed and values_ok


def _ops_of(plan: Any) -> list[str]:
    return [n.get("op") if isinstance(n.get("op"), str) else "" for n in _nodes_of(plan)]


def _nodes_of(plan: Any) -> list[dict[str, Any]]:
    nodes = plan.get("nodes") if isinstance(plan, Mapping) else None
    return [n for n in nodes if isinstance(n, dict)] if isinstance(nodes, list) else []


def _align(ops: Sequence[str], ref_ops: Sequence[str]) -> dict[int, int]:
    """Reference index -> plan index, by a longest common subsequence of ops (ties: earliest plan node)."""
    m, k = len(ops), len(ref_ops)
    table = [[0] * (k + 1) for _ in range(m + 1)]
    for i in range(m - 1, -1, -1):
        for j in range(k - 1, -1, -1):
            table[i][j] = table[i + 1][j + 1] + 1 if ops[i] == ref_ops[j] else max(table[i + 1][j], table[i][j + 1])
    pairs, i, j = {}, 0, 0
    while i < m and j < k:
        if ops[i] == ref_ops[j]:
            pairs[j] = i
            i, j = i + 1, j + 1
        elif table[i + 1][j] >= table[i][j + 1]:
            i += 1
        else:
            j += 1
    return pairs


def _dependencies(pairs: Mapping[int, int], model: PlanModel, ref: PlanModel) -> float:
    ref_index = {n.id: i for i, n in enumerate(ref.nodes)}
    edges = [(ref_index[d], j) for j, n in enumerate(ref.nodes) for d in n.deps if d in ref_index]
    if not edges:
        return 1.0
    deps = {n.id: n.deps for n in model.nodes}
    ids = [n.id for n in model.nodes]
    ok = sum(
        1 for u, v in edges if u in pairs and v in pairs and is_ancestor(ids[pairs[u]], deps[ids[pairs[v]]], deps.get)
    )
    return ok / len(edges)


def _binding(pairs: Mapping[int, int], nodes: Sequence[Mapping[str, Any]], ref: PlanModel, scene: SceneState) -> float:
    bound = scene.bound()
    slots = [
        (j, r, v)
        for j, n in enumerate(ref.nodes)
        if n.kind == "motor"
        for r, v in n.args.items()
        if r != "relation" and not (n.op in COMPOSITES and r in COMPOSITES[n.op].count_roles)
    ]
    if not slots:
        return 1.0
    hits = 0
    for j, role, entity in slots:
        if j not in pairs:
            continue
        args = nodes[pairs[j]].get("args")
        value = args.get(role) if isinstance(args, Mapping) else None
        if isinstance(value, str) and value.startswith("?"):
            value = bound.get(value[1:], value)
        hits += value == entity
    return hits / len(slots)
