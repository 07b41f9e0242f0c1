"""The episode report: one self-contained HTML page rebuilt from an episode trace alone.

`episode_html(records)` returns the page for the records of one trace (`runtime.trace.read_trace`). It opens
offline: the CSS is inline, the charts are inline SVG (`viz/svg.py`), the keyframes are the trace's own data
URLs, and there is no script and no external reference. Every string from the trace is escaped. The page is a
pure function of the records (no clock, no paths), so one trace always gives the same bytes.

Sections: the header (task, instruction, method, ablation, planner, exit status and reason, the judge's stages,
counts, time per part), the node timeline with events and decisions, the progress curve with the events, the
keyframes at each step the Task Manager was asked (the rollout figure: both views, the node, the decision and
its reason), the final graph with node statuses, the bindings and the belief as it evolved (each fact's values
with their evidence keyframes, linked), the Task Manager calls, and any error with its traceback.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from html import escape
from typing import Any

from harnesswam.viz import svg
from harnesswam.viz.view import EpisodeView, FactChange, integer, keyframe_of, number, strings, text

PARTS = ("sim", "wam", "progress", "manager", "recovery", "harness")  # runtime.trace.PARTS and the harness's own

CSS = """
body{font:14px/1.4 system-ui,-apple-system,'Segoe UI',Roboto,sans-serif;margin:0;background:#f4f5f7;color:#1d2330}
main{max-width:1340px;margin:0 auto;padding:16px 20px 40px}
h1{font-size:20px;margin:4px 0 2px}h2{font-size:16px;margin:22px 0 8px;border-bottom:1px solid #d5d9e0}
.instr{font-size:15px;margin:2px 0 10px;color:#39404f}
section{background:#fff;border:1px solid #dde1e7;border-radius:6px;padding:10px 14px;margin:12px 0}
.kv{display:grid;grid-template-columns:repeat(4,minmax(0,1fr));gap:4px 18px}
.kv div{white-space:nowrap;overflow:hidden;text-overflow:ellipsis}.kv b{color:#5b6475;font-weight:600}
.status{display:inline-block;padding:1px 8px;border-radius:10px;color:#fff;font-weight:600}
.st-success{background:#2e7d32}.st-failure{background:#c62828}.st-budget{background:#ef6c00}
.st-error{background:#6a1b9a}.st-unknown{background:#757575}
.stages span{display:inline-block;margin:2px 10px 2px 0}.yes{color:#2e7d32}.no{color:#c62828}
svg{width:100%;height:auto;display:block}svg.timebar{width:600px;height:14px;display:inline-block}
.axis,.grid{stroke:#9aa3b2;stroke-width:1}.grid{stroke:#e3e6eb}.tick{font-size:11px;fill:#5b6475}
.lbl{font-size:11px;fill:#5b6475;font-weight:600}.nlbl{font-size:11px;fill:#1d2330}
.note{font-size:13px;fill:#8a93a3}
.o-done{fill:#43a047}.o-failed{fill:#e53935}.o-running{fill:#9e9e9e}
rect.o-done,rect.o-failed,rect.o-running{stroke:#fff;stroke-width:1.5}
.cog{stroke:#1d2330;stroke-width:1.2}
.recovery{fill:#ffb300;fill-opacity:.55;stroke:#ef6c00;stroke-dasharray:3 2}
.ev{stroke-width:1.6}.ev-likely_complete{stroke:#2e7d32}.ev-stall{stroke:#ef6c00}.ev-regression{stroke:#c62828}
.ev-budget_exhausted{stroke:#6a1b9a}.ev-condition_change{stroke:#1565c0}.ev-periodic{stroke:#90a4ae}
.dot{stroke:#fff;stroke-width:1}.d-advance{fill:#2e7d32}.d-continue{fill:#90a4ae}.d-observe{fill:#1565c0}
.d-replan{fill:#ef6c00}.d-recover{fill:#f9a825}.d-terminate{fill:#c62828}
.band0{fill:#f3f6fb}.band1{fill:#e9eef6}.p{fill:none;stroke:#1565c0;stroke-width:1.8}
.c{fill:none;stroke:#ef6c00;stroke-width:1.4;stroke-dasharray:4 3}
.legend span{display:inline-block;margin-right:14px;font-size:12px;color:#39404f}
.sw{display:inline-block;width:12px;height:10px;margin-right:4px;vertical-align:-1px;border-radius:2px}
.strip{display:grid;grid-template-columns:repeat(auto-fill,minmax(262px,1fr));gap:10px}
.card{border:1px solid #dde1e7;border-radius:5px;padding:5px;background:#fafbfc}
.card:target{outline:3px solid #1565c0}.card img{width:128px;height:128px;display:inline-block}
.card .pics{display:flex;gap:2px}.card .step{font-weight:600;font-size:12px;margin:3px 0 1px}
.line{font-size:12px;margin:2px 0;border-left:4px solid #ccc;padding-left:5px;word-wrap:break-word}
.line b{font-weight:600}.line.d-advance{border-color:#2e7d32}.line.d-observe{border-color:#1565c0}
.line.d-replan{border-color:#ef6c00}.line.d-recover{border-color:#f9a825}.line.d-terminate{border-color:#c62828}
.line.d-continue{border-color:#90a4ae}.line.plan{border-color:#7e57c2}
.gn{stroke:#5b6475;stroke-width:1}.s-done{fill:#c8e6c9}.s-failed{fill:#ffcdd2}.s-running{fill:#e0e0e0}
.s-pending{fill:#fff}.s-replaced{fill:#eceff1;stroke-dasharray:4 3}.gid{font-size:12px;font-weight:600}
.gop{font-size:11px;fill:#39404f}.edge{fill:none;stroke:#8a93a3;stroke-width:1.2}.arrowhead{fill:#8a93a3}
table{border-collapse:collapse;width:100%;font-size:12px}th,td{text-align:left;padding:3px 6px;vertical-align:top}
th{background:#eef0f4;font-weight:600}tr:nth-child(even) td{background:#fafbfc}
.chg{display:inline-block;margin:1px 6px 1px 0;padding:0 4px;border-radius:3px;background:#eef2f8}
.chg.observed{background:#e3f2fd}.chg.inferred{background:#f3e5f5}.chg.unknown{background:#eceff1}
.chg.removed{background:#ffebee;text-decoration:line-through}
a.ev-id{color:#1565c0;text-decoration:none;font-family:ui-monospace,monospace;font-size:11px}
pre{white-space:pre-wrap;font-size:12px;background:#fff5f5;border:1px solid #f2c4c4;padding:8px}
.t-sim{fill:#42a5f5}.t-wam{fill:#66bb6a}.t-progress{fill:#ab47bc}.t-manager{fill:#ffa726}
.t-recovery{fill:#ffca28}.t-harness{fill:#78909c}
"""


def episode_html(records: Sequence[Mapping[str, Any]]) -> str:
    """The report page of one episode trace (module docstring)."""
    view = EpisodeView.of(records)
    task = text(view.start.get("task")) or "episode"
    parts = [
        _header(view),
        _section("Node timeline", svg.timeline(view) + _timeline_legend()),
        _section("Progress and completion", svg.progress_chart(view) + _progress_legend()),
        _section("Keyframes at the Task Manager's calls", _strip(view)),
        _section("Final graph", svg.graph_chart(view.graph) + _graph_table(view)),
        _section("Bindings", _bindings(view)),
        _section("Belief as it evolved", _belief(view)),
        _section("Task Manager calls", _calls(view)),
        _errors(view),
    ]
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>{escape(task)}: episode report</title><style>{CSS}</style></head><body><main>"
        + "".join(parts)
        + "</main></body></html>\n"
    )


def _section(title: str, body: str) -> str:
    return f"<section><h2>{escape(title)}</h2>{body}</section>"


def _method(view: EpisodeView) -> str:
    from harnesswam.runtime.baselines import method_label

    method = text((view.result or {}).get("method"))
    return method_label(method) if method else "(not recorded: the trace has no result)"


def _header(view: EpisodeView) -> str:
    s, result, end = view.start, view.result or {}, view.end or {}
    status = text(result.get("status") or end.get("status")) or "unknown"
    reason = text(result.get("reason") or end.get("reason")) or "the trace ends before the episode did"
    calls = result.get("manager_calls", end.get("calls"))
    budget = integer(s.get("budget"))
    cells = [
        ("method", _method(view)),
        ("ablation", text(s.get("ablation")) or "none (the full method)"),
        ("planner", text(s.get("planner"))),
        ("seed", text(result.get("seed"))),
        ("steps", f"{integer(result.get('steps'), view.last_step)} of {budget} (Ω)"),
        ("Task Manager calls", text(calls)),
        ("decisions", str(len(view.decisions))),
        ("events", str(len(view.events))),
        ("recoveries", text(result.get("recoveries", end.get("recoveries", len(view.recoveries))))),
        ("revisions", text(end.get("revisions", result.get("replans")))),
        ("node attempts", str(len(view.attempts))),
        ("wall time", f"{number(result.get('wall_time')) or 0:.1f} s" if "wall_time" in result else ""),
    ]
    kv = "".join(f"<div><b>{escape(k)}</b> {escape(v)}</div>" for k, v in cells)
    stages = result.get("stages")
    if isinstance(stages, dict) and stages:
        met = sum(v is True for v in stages.values())
        marks = "".join(
            f'<span class="{"yes" if v is True else "no"}">{"✓" if v is True else "✗"} {escape(text(k))}</span>'
            for k, v in stages.items()
        )
        stage_html = f'<div class="stages"><b>stages {met}/{len(stages)}</b> (the judge, after the loop): {marks}</div>'
    else:
        stage_html = '<div class="stages"><b>stages</b> not in the trace</div>'
    spent = end.get("time") if isinstance(end.get("time"), dict) else {}
    timing = ""
    if spent:
        items = ", ".join(f"{p} {number(spent.get(p)) or 0:.2f} s" for p in PARTS)
        timing = (
            f"<div><b>time per part</b> {svg.time_bar(spent, PARTS)} {escape(items)}; total "
            f"{number(spent.get('total')) or 0:.2f} s</div>"
        )
    cls = status if status in ("success", "failure", "budget", "error") else "unknown"
    return (
        f"<h1>{escape(text(s.get('task')) or 'episode')}</h1>"
        f'<div class="instr">{escape(text(s.get("instruction")))}</div>'
        f'<section><div><span class="status st-{cls}">{escape(status)}</span> {escape(reason)}</div>'
        f'<div class="kv" style="margin-top:8px">{kv}</div>{stage_html}{timing}</section>'
    )


def _legend(items: Sequence[tuple[str, str]]) -> str:
    return (
        '<div class="legend">'
        + "".join(f'<span><i class="sw" style="background:{c}"></i>{escape(name)}</span>' for name, c in items)
        + "</div>"
    )


def _timeline_legend() -> str:
    return _legend(
        [
            ("done", "#43a047"),
            ("failed", "#e53935"),
            ("running at the end", "#9e9e9e"),
            ("recovery", "#ffb300"),
            ("event: likely complete", "#2e7d32"),
            ("stall", "#ef6c00"),
            ("regression", "#c62828"),
            ("node budget", "#6a1b9a"),
            ("periodic", "#90a4ae"),
            ("decision dots: advance", "#2e7d32"),
            ("observe", "#1565c0"),
            ("replan", "#ef6c00"),
            ("recover", "#f9a825"),
            ("continue", "#90a4ae"),
            ("terminate", "#c62828"),
        ]
    )


def _progress_legend() -> str:
    return _legend(
        [
            ("progress p", "#1565c0"),
            ("completion probability c (dashed)", "#ef6c00"),
            ("node spans (shaded)", "#e9eef6"),
        ]
    )


def _images(view: EpisodeView, kf: str | None) -> str:
    views = view.keyframes.get(kf or "", {})
    return "".join(
        f'<img src="{escape(views[name])}" alt="{escape(f"{kf} {name} view")}" title="{name} view">'
        for name in ("agent", "wrist")
        if name in views
    )


def _strip(view: EpisodeView) -> str:
    if not view.moments:
        return '<p class="note">no keyframes or decisions in this trace</p>'
    node_at = {}
    for a in view.attempts:
        for step in range(a.start, (a.end if a.end is not None else view.last_step) + 1):
            node_at.setdefault(step, a.node)
    cards = []
    for m in view.moments:
        anchor = f' id="{escape(m.keyframe)}"' if m.keyframe else ""
        lines = (
            "".join(
                f'<div class="line {escape(c)}"><b>{escape(label)}</b> {escape(body)}</div>'
                for c, label, body in m.lines
            )
            or '<div class="line">(no decision at this step)</div>'
        )
        pics = _images(view, m.keyframe) if m.keyframe else '<div class="note">no keyframe (no Task Manager call)</div>'
        node = f" · {escape(node_at[m.step])}" if m.step in node_at else ""
        cards.append(
            f'<div class="card"{anchor}><div class="pics">{pics}</div>'
            f'<div class="step">step {m.step}{node}</div>{lines}</div>'
        )
    return f'<div class="strip">{"".join(cards)}</div>'


def _evidence(view: EpisodeView, ids: Sequence[str]) -> str:
    out = []
    for e in ids:
        kf = keyframe_of(e)
        if kf is not None and kf in view.keyframes:
            out.append(f'<a class="ev-id" href="#{escape(kf)}">{escape(e)}</a>')
        else:
            out.append(f'<span class="ev-id">{escape(e)}</span>')
    return " ".join(out)


def _graph_table(view: EpisodeView) -> str:
    if not view.graph:
        return '<p class="note">no plan in this trace</p>'
    rows = "".join(
        _row(
            escape(n.id),
            escape(n.op),
            escape(n.kind),
            escape(", ".join(n.deps)),
            escape(n.prompt),
            escape(n.status),
            n.attempts,
        )
        for n in view.graph
    )
    return _table(("node", "op", "kind", "deps", "prompt", "status", "attempts"), rows)


def _bindings(view: EpisodeView) -> str:
    if not view.bindings:
        return '<p class="note">no binding in this trace</p>'
    rows = "".join(
        _row(
            b["step"],
            "?" + escape(text(b.get("variable", b.get("var")))),
            escape(text(b.get("entity")) or "(unbound)"),
            escape(text(b.get("source"))),
            _evidence(view, strings(b.get("evidence"))),
            escape(text(b.get("reason"))),
        )
        for b in view.bindings
    )
    return _table(("step", "variable", "entity", "source", "evidence", "reason"), rows)


def _table(head: tuple[str, ...], rows: str) -> str:
    """A table with header cells `head` (markup-free literals) over `rows` (already built <tr> elements)."""
    return "<table><tr>" + "".join(f"<th>{h}</th>" for h in head) + f"</tr>{rows}</table>"


def _row(*cells: Any) -> str:
    """One <tr> of cells that are already escaped markup (or numbers)."""
    return "<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>"


def _value(v: Any) -> str:
    return json.dumps(v) if not isinstance(v, str) else v


def _change(view: EpisodeView, c: FactChange) -> str:
    if c.removed:
        return f'<span class="chg removed">removed @{c.step}</span>'
    conf = f" {c.confidence:.2f}" if c.confidence is not None else ""
    return (
        f'<span class="chg {escape(c.status)}">@{c.step} <b>{escape(_value(c.value))}</b> {escape(c.status)}'
        f"{conf} {_evidence(view, c.evidence)}</span>"
    )


def _belief(view: EpisodeView) -> str:
    if not view.facts:
        return '<p class="note">no belief change in this trace</p>'
    rows = "".join(
        f'<tr class="fact"><td>{escape(s)}</td><td>{escape(p)}</td><td>{escape(o)}</td>'
        f"<td>{''.join(_change(view, c) for c in history)}</td></tr>"
        for (s, p, o), history in view.facts.items()
    )
    note = (
        '<p class="note">Each change: @step, the value, its status (observed / inferred / unknown), the confidence'
        " and the evidence keyframes (links to their images); repeated sightings extend the evidence.</p>"
    )
    return note + _table(("subject", "predicate", "object", "changes"), rows)


def _calls(view: EpisodeView) -> str:
    if not view.calls:
        return '<p class="note">no Task Manager call in this trace</p>'
    rows = []
    for c in view.calls:
        latency = number(c.get("latency_s"))
        tokens = "/".join(text(c.get(k)) or "–" for k in ("prompt_tokens", "completion_tokens"))
        extra = "; ".join(strings(c.get("errors")) + ((text(c.get("fallback")),) if c.get("fallback") else ()))
        rows.append(
            _row(
                text(c.get("index")),
                c["step"],
                escape(text(c.get("kind"))),
                escape(text(c.get("reasoner"))),
                "" if latency is None else f"{latency:.3f} s",
                escape(tokens),
                text(c.get("attempts")),
                escape(extra),
            )
        )
    total = sum(number(c.get("latency_s")) or 0.0 for c in view.calls)
    head = ("#", "step", "kind", "reasoner", "latency", "tokens (prompt/completion)", "attempts", "errors, fallback")
    summary = f"<summary>{len(view.calls)} calls, {total:.2f} s in all</summary>"
    return f"<details>{summary}{_table(head, ''.join(rows))}</details>"


def _errors(view: EpisodeView) -> str:
    if not view.errors:
        return ""
    body = "".join(
        f"<p><b>{escape(text(e.get('error')))}</b> at step {integer(e.get('step'))}: "
        f"{escape(text(e.get('message')))}</p><pre>{escape(text(e.get('traceback')))}</pre>"
        for e in view.errors
    )
    return _section("Error", body)
