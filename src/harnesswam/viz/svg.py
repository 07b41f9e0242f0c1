"""Inline SVG charts of the episode report: the node timeline, the progress curve, the final graph, time per part.

Every chart is a string of SVG markup with every text escaped; the timeline and the progress curve share one x
axis (control steps), so they line up one above the other. Colours are CSS classes defined in `viz/report.py`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from html import escape

from harnesswam.viz.view import Attempt, EpisodeView, GraphNode, integer, number, text

WIDTH = 1200  # the charts' viewBox width (they scale to the page)
LEFT, RIGHT = 64, 16  # plot margins


def _x(step: float, span: int) -> float:
    return LEFT + (WIDTH - LEFT - RIGHT) * step / max(1, span)


def _ticks(span: int) -> list[int]:
    """Round step values for the x axis (about eight)."""
    raw = max(1, span) / 8
    base = 10 ** (len(str(int(raw))) - 1)
    unit = next(m * base for m in (1, 2, 5, 10) if m * base >= raw)
    return list(range(0, span + 1, unit))


def _axis(span: int, y: float) -> list[str]:
    out = [f'<line class="axis" x1="{LEFT}" y1="{y}" x2="{WIDTH - RIGHT}" y2="{y}"/>']
    for t in _ticks(span):
        x = _x(t, span)
        out.append(f'<line class="axis" x1="{x:.1f}" y1="{y}" x2="{x:.1f}" y2="{y + 4}"/>')
        out.append(f'<text class="tick" x="{x:.1f}" y="{y + 15}" text-anchor="middle">{t}</text>')
    return out


def _svg(height: float, body: Sequence[str], label: str) -> str:
    return (
        f'<svg viewBox="0 0 {WIDTH} {height:.0f}" role="img" aria-label="{escape(label)}">' + "".join(body) + "</svg>"
    )


def _title(*parts: object) -> str:
    return "<title>" + escape(" · ".join(text(p) for p in parts if text(p))) + "</title>"


def span_of(view: EpisodeView) -> int:
    """The x range of the step charts: the last step of the trace (at least 1)."""
    return max(1, view.last_step)


def timeline(view: EpisodeView) -> str:
    """One lane: a bar per node attempt coloured by outcome (a diamond for a cognitive node), recoveries as
    hatched bars, events as ticks above the lane and decisions as dots on them; node labels below, staggered."""
    span, top, lane = span_of(view), 34, 26
    out = _axis(span, top + lane + 58)
    out.append(f'<text class="lbl" x="4" y="{top + 17}">nodes</text><text class="lbl" x="4" y="14">events</text>')
    rows: list[float] = [-1e9, -1e9, -1e9]
    ordered = sorted(view.attempts, key=lambda a: a.kind == "cognitive")  # diamonds over the bars beside them
    out += [_attempt(a, span, top, lane) for a in ordered]
    for a in view.attempts:
        x = _x(a.start, span)
        name = a.node + (f" #{a.attempt}" if a.attempt > 1 else "")
        row = next((i for i, edge in enumerate(rows) if x >= edge), min(range(3), key=lambda i: rows[i]))
        rows[row] = x + 7 * len(name) + 8
        y = top + lane + 13 + 13 * row
        out.append(f'<text class="nlbl" x="{x + 1:.1f}" y="{y}">{escape(name)}</text>')
    for r in view.recoveries:
        end, steps = integer(r.get("step")), integer(r.get("steps"))
        x0, x1 = _x(end - steps, span), _x(end, span)
        out.append(
            f'<rect class="recovery" x="{x0:.1f}" y="{top - 3}" width="{max(3.0, x1 - x0):.1f}" '
            f'height="{lane + 6}">{_title("recovery", r.get("node"), f"{steps} steps")}</rect>'
        )
    decided: dict[int, list[Mapping[str, object]]] = {}
    for d in view.decisions:
        decided.setdefault(integer(d.get("step")), []).append(d)
    for e in view.events:
        x, kind = _x(integer(e.get("step")), span), text(e.get("event"))
        tip = _title(f"step {integer(e.get('step'))}", kind, e.get("node"), e.get("detail"))
        out.append(f'<line class="ev ev-{escape(kind)}" x1="{x:.1f}" y1="6" x2="{x:.1f}" y2="{top - 2}">{tip}</line>')
    for step, ds in decided.items():
        x = _x(step, span)
        for i, d in enumerate(ds):
            kind = text(d.get("decision"))
            tip = _title(f"step {step}", d.get("node"), kind, d.get("reason"))
            out.append(f'<circle class="dot d-{escape(kind)}" cx="{x:.1f}" cy="{8 + 7 * i}" r="4">{tip}</circle>')
    return _svg(top + lane + 80, out, "node timeline")


def _attempt(a: Attempt, span: int, top: float, lane: float) -> str:
    cls = "o-" + (a.outcome or "running")
    tip = _title(
        a.node,
        a.op,
        f"attempt {a.attempt}",
        f"steps {a.start}-{a.end if a.end is not None else '…'}",
        a.outcome or "running",
        a.failure,
        a.reason,
    )
    x0 = _x(a.start, span)
    if a.kind == "cognitive":
        cy, r = top + lane / 2, lane / 2 + 3
        cls += " cog"
        h = r / 1.6
        return f'<path class="{cls}" d="M{x0:.1f},{cy - r} l{h:.1f},{r} l{-h:.1f},{r} l{-h:.1f},{-r} z">{tip}</path>'
    end = a.end if a.end is not None else a.start
    width = max(3.0, _x(end, span) - x0)
    return f'<rect class="{cls}" x="{x0:.1f}" y="{top}" width="{width:.1f}" height="{lane}" rx="2">{tip}</rect>'


def progress_chart(view: EpisodeView) -> str:
    """Progress (solid) and completion probability (dashed) per node attempt on [0, 1], node spans shaded, events
    as vertical lines."""
    span, top, height = span_of(view), 10, 170
    bottom = top + height

    def y(v: float) -> float:
        return bottom - height * min(1.0, max(0.0, v))

    out = []
    for i, a in enumerate(a for a in view.attempts if a.kind != "cognitive"):
        x0 = _x(a.start, span)
        x1 = _x(a.end if a.end is not None else view.last_step, span)
        out.append(
            f'<rect class="band{i % 2}" x="{x0:.1f}" y="{top}" width="{max(1.0, x1 - x0):.1f}" '
            f'height="{height}">{_title(a.node, a.op)}</rect>'
        )
    for v in (0.0, 0.5, 1.0):
        out.append(f'<line class="grid" x1="{LEFT}" y1="{y(v):.1f}" x2="{WIDTH - RIGHT}" y2="{y(v):.1f}"/>')
        out.append(f'<text class="tick" x="{LEFT - 6}" y="{y(v) + 4:.1f}" text-anchor="end">{v:.1f}</text>')
    for e in view.events:
        x, kind = _x(integer(e.get("step")), span), text(e.get("event"))
        tip = _title(f"step {integer(e.get('step'))}", kind, e.get("node"), e.get("detail"))
        out.append(
            f'<line class="ev ev-{escape(kind)}" x1="{x:.1f}" y1="{top}" x2="{x:.1f}" y2="{bottom}">{tip}</line>'
        )
    for run in view.progress:
        for cls, k in (("p", 1), ("c", 2)):
            pts = " ".join(f"{_x(pt[0], span):.1f},{y(pt[k]):.1f}" for pt in run.points)
            out.append(f'<polyline class="{cls}" points="{pts}">{_title(run.node)}</polyline>')
    out += _axis(span, bottom)
    out.append(f'<text class="lbl" x="4" y="{top + 10}">p, c</text>')
    if not view.progress:
        out.append(
            f'<text class="note" x="{WIDTH / 2}" y="{top + height / 2}" text-anchor="middle">'
            "no progress estimates in this trace</text>"
        )
    return _svg(bottom + 24, out, "progress and completion")


def graph_chart(nodes: Sequence[GraphNode]) -> str:
    """The final graph, layered by dependency depth left to right (wrapped every `per_row` layers), each node
    coloured by its status."""
    if not nodes:
        return ""
    ids = {n.id: n for n in nodes}
    depth: dict[str, int] = {}

    def level(nid: str, seen: frozenset[str] = frozenset()) -> int:
        if nid not in depth:
            deps = [d for d in ids[nid].deps if d in ids and d not in seen]
            depth[nid] = 1 + max((level(d, seen | {nid}) for d in deps), default=-1)
        return depth[nid]

    layers: dict[int, list[GraphNode]] = {}
    for n in nodes:
        layers.setdefault(level(n.id), []).append(n)
    box_w, box_h, gap_x, gap_y, per_row = 138, 44, 26, 12, 8
    tallest = max(len(v) for v in layers.values())
    band = tallest * (box_h + gap_y) + 24
    where: dict[str, tuple[float, float]] = {}
    for d, members in sorted(layers.items()):
        row, col = divmod(d, per_row)
        for i, n in enumerate(members):
            where[n.id] = (12 + col * (box_w + gap_x), 12 + row * band + i * (box_h + gap_y))
    out = [
        '<defs><marker id="arrow" viewBox="0 0 8 8" refX="8" refY="4" markerWidth="7" markerHeight="7" '
        'orient="auto"><path d="M0,0 L8,4 L0,8 z" class="arrowhead"/></marker></defs>'
    ]
    for n in nodes:
        x1, y1 = where[n.id]
        for dep in n.deps:
            if dep in where:
                x0, y0 = where[dep]
                sx, sy, ex, ey = x0 + box_w, y0 + box_h / 2, x1, y1 + box_h / 2
                if ex > sx:
                    bend = max(30.0, (ex - sx) / 2)
                    d = f"M{sx:.0f},{sy:.0f} C{sx + bend:.0f},{sy:.0f} {ex - bend:.0f},{ey:.0f} {ex:.0f},{ey:.0f}"
                else:  # to a layer on a later row (or back): down into the gap under the source's row, then across
                    gap = 12 + (depth[dep] // per_row + 1) * band - 10
                    d = f"M{x0 + box_w / 2:.0f},{y0 + box_h:.0f} V{gap:.0f} H{ex - 8:.0f} V{ey:.0f} H{ex:.0f}"
                out.append(f'<path class="edge" marker-end="url(#arrow)" d="{d}"/>')
    for n in nodes:
        x, y = where[n.id]
        tip = _title(n.id, n.op, n.kind, n.prompt, n.status, f"{n.attempts} attempt(s)" if n.attempts else "")
        op = n.op if len(n.op) <= 20 else n.op[:19] + "…"
        label = n.id if len(n.id) <= 19 else n.id[:18] + "…"
        shape = "cog" if n.kind == "cognitive" else "mot"
        out.append(
            f'<g>{tip}<rect class="gn s-{escape(n.status)} {shape}" x="{x}" y="{y}" width="{box_w}" '
            f'height="{box_h}" rx="{14 if shape == "cog" else 4}"/>'
            f'<text class="gid" x="{x + 8}" y="{y + 17}">{escape(label)}</text>'
            f'<text class="gop" x="{x + 8}" y="{y + 34}">{escape(op)} · {escape(n.status)}</text></g>'
        )
    rows = max(d // per_row for d in layers) + 1
    width = min(per_row, max(layers) + 1) * (box_w + gap_x) + 12
    return (
        f'<svg viewBox="0 0 {width} {rows * band:.0f}" '
        f'style="max-width:{width}px" role="img" aria-label="final graph">' + "".join(out) + "</svg>"
    )


def time_bar(spent: Mapping[str, object], parts: Sequence[str]) -> str:
    """A stacked bar of the seconds per part of the loop."""
    total = sum(v for p in parts if (v := number(spent.get(p))) is not None)
    if total <= 0:
        return ""
    out, x = [], 0.0
    for p in parts:
        v = number(spent.get(p)) or 0.0
        w = 600 * v / total
        if w > 0:
            out.append(
                f'<rect class="t-{escape(p)}" x="{x:.1f}" y="0" width="{w:.1f}" height="14">'
                f"{_title(p, f'{v:.2f} s')}</rect>"
            )
        x += w
    head = '<svg viewBox="0 0 600 14" class="timebar" role="img"'
    return f'{head} aria-label="time per part">{"".join(out)}</svg>'
