"""What an episode trace says, read once into typed records for the report (`viz/report.py`) and its charts.

`EpisodeView.of(records)` takes the records of `runtime.trace.read_trace` (or `Trace.records`) and never
raises on a trace that ends early (an error, a killed process) or lacks parts (WAM + Whole Task has no plan, no
progress and no Task Manager call): every missing piece is empty or None. Evidence ids name keyframes
(``kf<step>`` or ``kf<step>-<n>``, the n-th keyframe the Task Manager stored at that step); the trace keeps one
image per step, so every id of a step shows that step's ``kf<step>`` image.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

_KEYFRAME_ID = re.compile(r"kf(\d+)(?:-\d+)?")
_IMAGE_URL = re.compile(r"data:image/(?:jpeg|png);base64,[A-Za-z0-9+/=]*")


def keyframe_of(evidence_id: str) -> str | None:
    """The keyframe record id (``kf<step>``) an evidence id names, or None if it names none."""
    match = _KEYFRAME_ID.fullmatch(evidence_id)
    return f"kf{int(match.group(1))}" if match else None


def image_url(value: Any) -> str | None:
    """`value` if it is a base64 JPEG or PNG data URL (nothing else may reach an img src), else None."""
    return value if isinstance(value, str) and _IMAGE_URL.fullmatch(value) else None


def text(value: Any) -> str:
    """A record field as text ("" for a missing one)."""
    return "" if value is None else value if isinstance(value, str) else str(value)


def integer(value: Any, default: int = 0) -> int:
    return value if isinstance(value, int) and not isinstance(value, bool) else default


def number(value: Any) -> float | None:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def mapping(value: Any) -> Mapping[str, Any]:
    return value if isinstance(value, dict) else {}


def strings(value: Any) -> tuple[str, ...]:
    return tuple(text(v) for v in value) if isinstance(value, list) else ()


def items(value: Any) -> list[Any]:
    return value if isinstance(value, list) else []


@dataclass(frozen=True)
class Attempt:
    """One attempt of a node, from its node_start to its node_end (None: the trace ended with it running)."""

    node: str
    op: str
    kind: str  # motor | cognitive
    attempt: int
    start: int
    end: int | None
    outcome: str | None  # done | failed | None
    failure: str | None
    reason: str
    prompt: str


@dataclass(frozen=True)
class Moment:
    """What happened at one step the report shows a card for: the keyframe and the records of that step."""

    step: int
    keyframe: str | None  # the keyframe record id, when the trace has one at this step
    lines: tuple[tuple[str, str, str], ...]  # (css class, label, text): decisions, acquisitions, plans, the goal


@dataclass(frozen=True)
class FactChange:
    """One change of a fact: its new value and status, or its removal."""

    step: int
    value: Any
    status: str
    confidence: float | None
    evidence: tuple[str, ...]
    removed: bool = False


@dataclass(frozen=True)
class GraphNode:
    id: str
    op: str
    kind: str
    deps: tuple[str, ...]
    prompt: str
    status: str  # done | failed | running | pending | replaced
    attempts: int


@dataclass(frozen=True)
class ProgressRun:
    """Consecutive progress estimates of one node attempt: (step, progress, completion) points."""

    node: str
    points: tuple[tuple[int, float, float], ...]


@dataclass
class EpisodeView:
    """The parts of one episode trace the report shows (module docstring)."""

    start: Mapping[str, Any]
    result: Mapping[str, Any] | None
    end: Mapping[str, Any] | None
    errors: list[Mapping[str, Any]]
    last_step: int
    keyframes: dict[str, Mapping[str, str]]  # kf<step> -> view name -> data URL
    attempts: list[Attempt]
    events: list[Mapping[str, Any]]
    decisions: list[Mapping[str, Any]]
    recoveries: list[Mapping[str, Any]]
    progress: list[ProgressRun]
    facts: dict[tuple[str, str, str], list[FactChange]]
    bindings: list[Mapping[str, Any]]
    calls: list[Mapping[str, Any]]
    graph: list[GraphNode]
    moments: list[Moment] = field(default_factory=list)

    @classmethod
    def of(cls, records: Sequence[Mapping[str, Any]]) -> EpisodeView:
        by_kind: dict[str, list[Mapping[str, Any]]] = {}
        for r in records:
            by_kind.setdefault(text(r.get("kind")), []).append(r)
        first = by_kind.get("episode_start", [{}])[0]
        results = by_kind.get("result", [])
        ends = by_kind.get("episode_end", [])
        keyframes = {}
        for r in by_kind.get("keyframe", []):
            views = {k: u for k, v in mapping(r.get("views")).items() if (u := image_url(v)) is not None}
            keyframes[text(r.get("keyframe")) or f"kf{integer(r.get('step'))}"] = views
        view = cls(
            start=first,
            result=mapping(results[-1].get("result")) if results else None,
            end=ends[-1] if ends else None,
            errors=by_kind.get("error", []),
            last_step=max((integer(r.get("step")) for r in records), default=0),
            keyframes=keyframes,
            attempts=_attempts(records),
            events=by_kind.get("event", []),
            decisions=by_kind.get("decision", []),
            recoveries=[{**mapping(r), "step": integer(r.get("step"))} for r in by_kind.get("recovery", [])],
            progress=_progress(records),
            facts=_facts(by_kind.get("belief_delta", [])),
            bindings=[
                {**mapping(r.get("binding")), "step": integer(r.get("step"))} for r in by_kind.get("binding", [])
            ],
            calls=[{**mapping(r.get("call")), "step": integer(r.get("step"))} for r in by_kind.get("call", [])],
            graph=[],
        )
        view.graph = _graph(records, view.attempts)
        view.moments = _moments(records, keyframes)
        return view


def _attempts(records: Sequence[Mapping[str, Any]]) -> list[Attempt]:
    open_: dict[str, Mapping[str, Any]] = {}
    done: list[tuple[Mapping[str, Any], Mapping[str, Any] | None]] = []
    for r in records:
        node = text(r.get("node"))
        if r.get("kind") == "node_start":
            if node in open_:  # a start without an end: close it where the next one begins
                done.append((open_.pop(node), None))
            open_[node] = r
        elif r.get("kind") == "node_end" and node in open_:
            done.append((open_.pop(node), r))
    done.extend((r, None) for r in open_.values())
    out = []
    for s, e in done:
        out.append(
            Attempt(
                node=text(s.get("node")),
                op=text(s.get("op")),
                kind=text(s.get("node_kind")) or "motor",
                attempt=integer(s.get("attempt"), 1),
                start=integer(s.get("step")),
                end=None if e is None else integer(e.get("step")),
                outcome=None if e is None else text(e.get("outcome")),
                failure=None if e is None or e.get("failure") is None else text(e.get("failure")),
                reason="" if e is None else text(e.get("reason")),
                prompt=text(s.get("prompt")),
            )
        )
    return sorted(out, key=lambda a: (a.start, a.end if a.end is not None else a.start))


def _progress(records: Sequence[Mapping[str, Any]]) -> list[ProgressRun]:
    """Progress chunks joined into runs: a run breaks where the node changes or a node attempt starts."""
    runs: list[ProgressRun] = []
    points: list[tuple[int, float, float]] = []
    node = None

    def close() -> None:
        if points:
            runs.append(ProgressRun(node or "", tuple(points)))

    for r in records:
        if r.get("kind") == "node_start":
            close()
            points, node = [], text(r.get("node"))
        elif r.get("kind") == "progress":
            if text(r.get("node")) != node:
                close()
                points, node = [], text(r.get("node"))
            p, c, first = r.get("p"), r.get("c"), integer(r.get("first"))
            if isinstance(p, list) and isinstance(c, list):
                for i, (pi, ci) in enumerate(zip(p, c, strict=False)):
                    if number(pi) is not None and number(ci) is not None:
                        points.append((first + i, float(pi), float(ci)))
    close()
    return runs


def _facts(deltas: Sequence[Mapping[str, Any]]) -> dict[tuple[str, str, str], list[FactChange]]:
    """Each fact's history: a change where its value or status changed, else the evidence of the last one grows."""
    facts: dict[tuple[str, str, str], list[FactChange]] = {}
    for r in deltas:
        step = integer(r.get("step"))
        for f in items(r.get("facts")):
            if not isinstance(f, dict):
                continue
            key = (text(f.get("subject")), text(f.get("predicate")), text(f.get("object")))
            history = facts.setdefault(key, [])
            change = FactChange(
                step, f.get("value"), text(f.get("status")), number(f.get("confidence")), strings(f.get("evidence"))
            )
            last = history[-1] if history else None
            if last is not None and not last.removed and (last.value, last.status) == (change.value, change.status):
                evidence = last.evidence + tuple(e for e in change.evidence if e not in last.evidence)
                history[-1] = FactChange(last.step, last.value, last.status, change.confidence, evidence)
            else:
                history.append(change)
        for key in items(r.get("removed")):
            if isinstance(key, list) and len(key) == 3:
                k = (text(key[0]), text(key[1]), text(key[2]))
                facts.setdefault(k, []).append(FactChange(step, None, "", None, (), removed=True))
    return dict(sorted(facts.items()))


def _graph(records: Sequence[Mapping[str, Any]], attempts: Sequence[Attempt]) -> list[GraphNode]:
    """The final graph: the first executable projection, changed by each revision (replaced out, added in, each
    added node as the latest projection describes it, or as it was), with each node's last status."""
    nodes: dict[str, Mapping[str, Any]] = {}
    known: dict[str, Mapping[str, Any]] = {}
    replaced: set[str] = set()
    for r in records:
        if r.get("kind") == "projection":
            result = mapping(r.get("result"))
            compiled = {text(n.get("id")): n for n in items(result.get("nodes")) if isinstance(n, dict)}
            known.update(compiled)
            if not nodes and result.get("status") == "executable":
                nodes = dict(compiled)
        elif r.get("kind") == "revision":
            revision = mapping(r.get("revision"))
            added = set(strings(revision.get("added")))
            for nid in strings(revision.get("replaced")):
                if nid not in added and nid in nodes:
                    replaced.add(nid)
            for nid in strings(revision.get("added")):
                nodes[nid] = known.get(nid, nodes.get(nid, {"id": nid}))
                replaced.discard(nid)
    last: dict[str, Attempt] = {}
    count: dict[str, int] = {}
    for a in attempts:
        last[a.node] = a
        count[a.node] = count.get(a.node, 0) + 1
    if not nodes:  # no plan (WAM + Whole Task, or a trace that ended first): the attempts are the graph
        nodes = {a.node: {"id": a.node, "op": a.op, "kind": a.kind} for a in attempts}
    out = []
    for nid, n in nodes.items():
        a = last.get(nid)
        status = "replaced" if nid in replaced else "pending" if a is None else (a.outcome or "running")
        prompt = a.prompt if a is not None and a.prompt else text(n.get("prompt"))
        out.append(
            GraphNode(
                nid,
                text(n.get("op")) or (a.op if a else ""),
                text(n.get("kind")) or "motor",
                strings(n.get("deps")),
                prompt,
                status,
                count.get(nid, 0),
            )
        )
    return out


def _moments(records: Sequence[Mapping[str, Any]], keyframes: Mapping[str, Any]) -> list[Moment]:
    """A card per step with a keyframe or a decision: what the Task Manager (or the switching rule) did there."""
    lines: dict[int, list[tuple[str, str, str]]] = {}
    for r in records:
        step, kind = integer(r.get("step")), r.get("kind")
        entry = None
        if kind == "decision":
            label = f"{text(r.get('node'))} · {text(r.get('event'))} → {text(r.get('decision'))}"
            entry = (f"d-{text(r.get('decision'))}", label, f"{text(r.get('outcome'))}: {text(r.get('reason'))}")
        elif kind == "acquire":
            d = mapping(r.get("decision"))
            label = f"{text(r.get('node'))} · acquire → {text(d.get('decision'))}"
            entry = (f"d-{text(d.get('decision'))}", label, text(d.get("reason")))
        elif kind == "plan":
            entry = ("plan", "plan", text(r.get("reason")))
        elif kind == "recovery":
            entry = ("d-recover", f"{text(r.get('node'))} · recovery", _recovery_text(r))
        elif kind == "goal":
            satisfied = r.get("satisfied") is True
            entry = (
                "d-advance" if satisfied else "d-terminate",
                "goal " + ("verified" if satisfied else "not verified"),
                text(r.get("reason")),
            )
        elif kind == "error":
            entry = ("d-terminate", "error", f"{text(r.get('error'))}: {text(r.get('message'))}")
        if entry is not None:
            lines.setdefault(step, []).append(entry)
    steps = sorted(set(lines) | {int(m.group(1)) for k in keyframes if (m := re.fullmatch(r"kf(\d+)", k))})
    return [Moment(s, f"kf{s}" if f"kf{s}" in keyframes else None, tuple(lines.get(s, ()))) for s in steps]


def _recovery_text(r: Mapping[str, Any]) -> str:
    joint, grip = number(r.get("joint_error")), number(r.get("gripper_error"))
    residual = "" if joint is None else f", residual joint error {joint:.3f} rad"
    residual += "" if grip is None else f", gripper {grip:.3f}"
    return f"drove back to (q0, u0) in {integer(r.get('steps'))} steps{residual}"
