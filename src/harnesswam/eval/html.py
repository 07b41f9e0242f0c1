"""The HTML report of an evaluation, ``out/report.html``: one self-contained page rebuilt from the results log and
the manifest alone.

It opens offline: the CSS is inline, the charts are inline SVG, and there is no script and no external reference.
Sections: the main table and the ablation table (`eval.report.tables`: SR_task and SR_sub with their 95 % Wilson
intervals per family and on average; the oracle row carries its upper-bound label), a bar chart per family (a
bar per row and rate, the interval drawn as an error bar, n beside it), one line per episode linking to that
episode's own report (`viz.report.episode_html`, written to ``out/episodes/<name>.html`` from its trace; an
episode whose trace is missing or unreadable gets a line without a link and the reason), and the manifest (the
resolved options, git revision, versions, seeds; `eval.manifest`). Every string is escaped.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from html import escape
from pathlib import Path
from typing import Any
from urllib.parse import quote

from harnesswam.eval.tables import AVERAGE, METRICS, Row, Table
from harnesswam.manager.reasoners.base import ORACLE_METHOD
from harnesswam.types import EpisodeResult

REPORT = "report.html"
EPISODES = "episodes"  # the episodes' own reports, beside the traces/ they are built from
UPPER_BOUND_NOTE = "The oracle plans from privileged simulator state: an upper bound, not a method."

CSS = """
body{font:14px/1.4 system-ui,-apple-system,'Segoe UI',Roboto,sans-serif;margin:0;background:#f4f5f7;color:#1d2330}
main{max-width:1240px;margin:0 auto;padding:16px 20px 40px}h1{font-size:21px;margin:6px 0 2px}
h2{font-size:16px;margin:4px 0 10px;border-bottom:1px solid #d5d9e0;padding-bottom:3px}
.sub{color:#4a5262;margin:0 0 8px}.note{color:#5b6475;font-size:12px;margin:6px 0 0}
section{background:#fff;border:1px solid #dde1e7;border-radius:6px;padding:10px 14px;margin:12px 0}
table{border-collapse:collapse;width:100%;font-size:13px}th,td{padding:3px 7px;text-align:left;vertical-align:top}
th{background:#eef0f4;font-weight:600}tr:nth-child(even) td{background:#fafbfc}
table.rates td.r,table.rates th.r{text-align:center;white-space:nowrap}table.rates td.r b{font-size:14px}
table.rates .ci{color:#5b6475;font-size:11px;display:block}.scroll{overflow-x:auto}
table.rates tr.upper td{font-style:italic;color:#4a5262}
table.rates th.fam{border-left:2px solid #fff}table.eps td.n{text-align:right;font-variant-numeric:tabular-nums}
.status{display:inline-block;padding:0 7px;border-radius:9px;color:#fff;font-weight:600;font-size:12px}
.st-success{background:#2e7d32}.st-failure{background:#c62828}.st-budget{background:#ef6c00}.st-error{background:#6a1b9a}
.charts{display:grid;grid-template-columns:repeat(auto-fill,minmax(580px,1fr));gap:12px}
.chart h3{font-size:14px;margin:0 0 4px}svg{width:100%;height:auto;display:block}
.b-sr_task{fill:#1565c0}.b-sr_sub{fill:#90caf9}.err{stroke:#1d2330;stroke-width:1.3}.grid{stroke:#e3e6eb}
.axis{stroke:#9aa3b2}.tick{font-size:11px;fill:#5b6475}.lbl{font-size:12px;fill:#1d2330}.tag{font-size:10px;fill:#5b6475}.nn{font-size:11px;fill:#5b6475}
.legend span{display:inline-block;margin-right:14px;font-size:12px}
.sw{display:inline-block;width:12px;height:10px;margin-right:4px;border-radius:2px;vertical-align:-1px}
.kv{display:grid;grid-template-columns:290px 1fr;gap:2px 12px;font-size:13px}.kv b{color:#4a5262;font-weight:600}
code{font:12px ui-monospace,monospace;background:#f1f3f6;padding:0 3px;border-radius:3px;word-break:break-all}
a{color:#1565c0}.none{color:#8a93a3}
"""


@dataclass(frozen=True)
class EpisodeLine:
    """One episode of the report: its result and the relative link to its own report (None: `missing` says why,
    `detail` how)."""

    result: EpisodeResult
    link: str | None
    missing: str = ""
    detail: str = ""


def write_report(
    out: Path,
    results: Sequence[EpisodeResult],
    tables: Mapping[str, Table],
    manifest: Mapping[str, Any] | None,
) -> Path:
    """Write each episode's report under ``out/episodes/`` and the evaluation's page at ``out/report.html``
    (atomically); return the page's path."""
    from harnesswam._io import atomic_write_bytes

    lines = episode_pages(Path(out), results)
    page = evaluation_html(lines, tables, manifest)
    return atomic_write_bytes(Path(out) / REPORT, page.encode("utf-8"), force=True)


def episode_pages(out: Path, results: Sequence[EpisodeResult]) -> list[EpisodeLine]:
    """Build the report of every episode whose trace can be read (``out/traces/<name>`` first, then the path the
    result recorded) as ``out/episodes/<name>.html``."""
    from harnesswam._io import atomic_write_bytes
    from harnesswam.errors import UserError
    from harnesswam.eval.runner import TRACES
    from harnesswam.runtime.episode import trace_path
    from harnesswam.runtime.trace import read_trace
    from harnesswam.viz.report import episode_html

    lines = []
    for r in results:
        expected = trace_path(out / TRACES, r.task, r.seed, r.method, r.ablation)
        found = next((p for p in (expected, Path(r.trace or expected)) if p.is_file()), None)
        if found is None:
            lines.append(EpisodeLine(r, None, "no trace"))
            continue
        try:
            page = episode_html(read_trace(found))
        except UserError as exc:  # a torn or foreign trace: this episode's line says so, the report goes on
            lines.append(EpisodeLine(r, None, "unreadable trace", str(exc)))
            continue
        name = expected.name.removesuffix(".trace.jsonl") + ".html"
        (out / EPISODES).mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(out / EPISODES / name, page.encode("utf-8"), force=True)
        lines.append(EpisodeLine(r, f"{EPISODES}/{name}"))
    return lines


def evaluation_html(
    lines: Sequence[EpisodeLine], tables: Mapping[str, Table], manifest: Mapping[str, Any] | None
) -> str:
    """The page (module docstring): a pure function of its arguments."""
    results = [line.result for line in lines]
    tasks = sorted({r.task for r in results})
    started = _get(manifest, "started")
    git = _git_text(_get(manifest, "git")) if manifest else "unknown (no manifest)"
    sub = f"{len(results)} episodes on {len(tasks)} task(s); started {started or 'unknown'}; source {git}"
    body = [f"<h1>HarnessWAM evaluation</h1><p class='sub'>{escape(sub)}</p>"]
    for table in tables.values():
        note = UPPER_BOUND_NOTE if any(r.method == ORACLE_METHOD for r in table.rows) else ""
        body.append(_section(table.title, _rates(table) + _note(note)))
    body.append(_section("Success rates per family", _charts(tables)))
    body.append(_section(f"Episodes ({len(lines)})", _episodes(lines)))
    body.append(_section("Manifest", _manifest(manifest)))
    return (
        '<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width,initial-scale=1">'
        f"<title>HarnessWAM evaluation</title><style>{CSS}</style></head>"
        f"<body><main>{''.join(body)}</main></body></html>"
    )


def _section(title: str, body: str) -> str:
    return f"<section><h2>{escape(title)}</h2>{body}</section>"


def _note(text: str) -> str:
    return f'<p class="note">{escape(text)}</p>' if text else ""


def _family(family: str) -> str:
    return "Average" if family == AVERAGE else family.capitalize()


def _rates(table: Table) -> str:
    """The table as HTML: a column per metric (SR_task, SR_sub; LIBERO's SR_RC) per family and the average, each cell
    with its interval."""
    head = '<tr><th rowspan="2">method</th>' + "".join(
        f'<th class="r fam" colspan="{len(table.metrics)}">{escape(_family(f))}</th>' for f in table.columns
    )
    names = [name for _, name, _ in table.metrics]
    head += "</tr><tr>" + "".join(f'<th class="r">{escape(name)}</th>' for _ in table.columns for name in names)
    rows = []
    for i, row in enumerate(table.rows):
        n = table.cells[(i, AVERAGE, "sr_task")].n
        cells = []
        for f in table.columns:
            for metric, name, _ in table.metrics:
                rate = table.cells[(i, f, metric)]
                title = f"{row.label}, {_family(f)} {name}: n = {rate.n}"
                if rate.value is None:
                    cells.append(f'<td class="r none" title="{escape(title)}">-</td>')
                else:
                    ci = f"[{100 * rate.low:.1f}, {100 * rate.high:.1f}]"
                    cells.append(
                        f'<td class="r" title="{escape(title)}"><b>{100 * rate.value:.1f}</b> '
                        f'<span class="ci">{ci}</span></td>'
                    )
        upper = ' class="upper"' if row.method == ORACLE_METHOD else ""
        rows.append(f"<tr{upper}><td>{escape(row.label)} <span class='ci'>(n={n})</span></td>{''.join(cells)}</tr>")
    caption = "Percent, with the 95 % Wilson interval; n = episodes of the row (Average pools every episode)."
    return f'<div class="scroll"><table class="rates">{head}</tr>{"".join(rows)}</table></div>{_note(caption)}'


def chart_rows(tables: Mapping[str, Table]) -> list[tuple[Table, int]]:
    """Every row of the tables once (a row shared by two tables, e.g. HarnessWAM, is drawn once)."""
    seen, out = set(), []
    for table in tables.values():
        for i, row in enumerate(table.rows):
            if (row.method, row.ablation) not in seen:
                seen.add((row.method, row.ablation))
                out.append((table, i))
    return out


def _charts(tables: Mapping[str, Table]) -> str:
    rows = chart_rows(tables)
    if not rows:
        return _note("No episodes.")
    columns = next(iter(tables.values())).columns
    families = [f for f in columns if f != AVERAGE or len(columns) > 2]  # one family: its chart is the average
    legend = "".join(
        f'<span><i class="sw b-{m}" style="background:{c}"></i>{escape(n)}</span>'
        for (m, n, _), c in zip(METRICS, ("#1565c0", "#90caf9"), strict=True)
    )
    charts = "".join(f'<div class="chart"><h3>{escape(_family(f))}</h3>{bar_chart(rows, f)}</div>' for f in families)
    legend += "<span>error bar: 95 % Wilson interval</span>"
    return f'<div class="legend">{legend}</div><div class="charts">{charts}</div>'


def bar_chart(rows: Sequence[tuple[Table, int]], family: str) -> str:
    """Horizontal bars: per row, SR_task and SR_sub in `family` (percent), each with its interval as an error bar
    and n at the right; a row without episodes there shows "no episodes"."""
    width, left, right, top, group, bar = 640, 262, 50, 22, 40, 13
    x0, x1 = left, width - right
    height = top + group * len(rows) + 8

    def x(value: float) -> float:
        return x0 + (x1 - x0) * value

    out = []
    for t in (0, 0.25, 0.5, 0.75, 1.0):
        out.append(f'<line class="grid" x1="{x(t):.1f}" y1="{top - 4}" x2="{x(t):.1f}" y2="{height - 6}"/>')
        out.append(f'<text class="tick" x="{x(t):.1f}" y="{top - 8}" text-anchor="middle">{100 * t:.0f}%</text>')
    out.append(f'<line class="axis" x1="{x0}" y1="{top - 4}" x2="{x0}" y2="{height - 6}"/>')
    for k, (table, i) in enumerate(rows):
        row: Row = table.rows[i]
        y = top + k * group
        main, _, tags = row.label.partition(" [")  # a labelled row: its labels on a second, smaller line
        label = main if len(main) <= 40 else main[:39] + "…"
        ly = y + group / 2 - (6 if tags else 0)
        out.append(f'<text class="lbl" x="{left - 8}" y="{ly}" text-anchor="end" dominant-baseline="middle">'
                   f"<title>{escape(row.label)}</title>{escape(label)}</text>")  # fmt: skip
        if tags:
            tag = "[" + tags if len(tags) <= 44 else "[" + tags[:43] + "…"
            out.append(f'<text class="tag" x="{left - 8}" y="{ly + 13}" text-anchor="end" dominant-baseline="middle">'
                       f"{escape(tag)}</text>")  # fmt: skip
        for j, (metric, name, _) in enumerate(METRICS):
            rate = table.cells[(i, family, metric)]
            by = y + 5 + j * (bar + 2)
            if rate.value is None:
                if j == 0:
                    out.append(f'<text class="nn" x="{x0 + 6}" y="{by + bar}">no episodes</text>')
                continue
            tip = f"{row.label} · {name} {rate.percent()} · n = {rate.n}"
            out.append(
                f'<rect class="b-{metric}" x="{x0}" y="{by}" width="{x(rate.value) - x0:.1f}" height="{bar}">'
                f"<title>{escape(tip)}</title></rect>"
            )
            mid, lo, hi = by + bar / 2, x(rate.low), x(rate.high)
            out.append(f'<line class="err" x1="{lo:.1f}" y1="{mid}" x2="{hi:.1f}" y2="{mid}"/>')
            for end in (lo, hi):
                out.append(f'<line class="err" x1="{end:.1f}" y1="{by + 2}" x2="{end:.1f}" y2="{by + bar - 2}"/>')
        n = table.cells[(i, family, "sr_task")].n
        out.append(f'<text class="nn" x="{x1 + 6}" y="{y + group / 2}" dominant-baseline="middle">n={n}</text>')
    label = f"SR_task and SR_sub per method, {_family(family)}"
    return f'<svg viewBox="0 0 {width} {height}" role="img" aria-label="{escape(label)}">{"".join(out)}</svg>'


EPISODE_HEAD = ("task", "seed", "method", "ablation", "status", "SR_sub", "steps", "TM calls", "recoveries",
                "replans", "wall time", "report")  # fmt: skip


def _episodes(lines: Sequence[EpisodeLine]) -> str:
    rows = []
    for line in lines:
        r = line.result
        met, total = sum(r.stages.values()), len(r.stages)
        if line.link is not None:
            report = f'<a href="{escape(quote(line.link))}">episode report</a>'
        else:
            report = f'<span class="none" title="{escape(line.detail)}">{escape(line.missing)}</span>'
        status = escape(r.status.value)
        text = (escape(r.task), escape(r.method), escape(r.ablation) or '<span class="none">-</span>',
                f'<span class="status st-{status}" title="{escape(r.reason)}">{status}</span>')  # fmt: skip
        numbers = (r.seed, f"{r.sr_sub:.2f} ({met}/{total})", r.steps, r.manager_calls, r.recoveries, r.replans,
                   f"{r.wall_time:.1f} s")  # fmt: skip
        cells = [f"<td>{text[0]}</td>", f'<td class="n">{numbers[0]}</td>']
        cells += [f"<td>{c}</td>" for c in text[1:]] + [f'<td class="n">{c}</td>' for c in numbers[1:]]
        rows.append("<tr>" + "".join(cells) + f"<td>{report}</td></tr>")
    head = "".join(f"<th>{escape(h)}</th>" for h in EPISODE_HEAD)
    return f'<table class="eps"><tr>{head}</tr>{"".join(rows)}</table>'


def _manifest(manifest: Mapping[str, Any] | None) -> str:
    if not manifest:
        return _note("No manifest (evaluation.json): the options, revision and versions are unknown.")
    config, run = _get(manifest, "config") or {}, _get(manifest, "run") or {}
    checkpoint = config.get("progress_checkpoint") or {}
    versions = manifest.get("versions") or {}
    items = [
        ("started (UTC)", manifest.get("started")),
        ("git revision", _git_text(manifest.get("git"))),
        ("python", manifest.get("python")),
        ("platform", manifest.get("platform")),
        *((f"version of {k}", v if v is not None else "not installed") for k, v in versions.items()),
        ("tasks", ", ".join(map(str, config.get("tasks") or ()))),
        ("methods", ", ".join(map(str, config.get("methods") or ()))),
        ("ablations", ", ".join(map(str, config.get("ablations") or ())) or "none"),
        *((f"seeds of {g}", f"{seed_ranges(s)} ({len(s)})") for g, s in (config.get("seeds") or {}).items()),
        *((f"episode option {k}", v) for k, v in (config.get("episode") or {}).items()),
        *(
            [("progress signal", f"{config['progress_signal']} (no estimator, no checkpoint)")]
            if config.get("progress_signal")
            else [
                ("progress checkpoint", checkpoint.get("path")),
                ("its sha256", checkpoint.get("sha256")),
                ("its training seeds", seed_ranges(checkpoint.get("training_seeds"))),
            ]
        ),
        *((f"run: {k}", v) for k, v in run.items()),
    ]
    for k, resume in enumerate(manifest.get("resumes") or (), 1):
        if isinstance(resume, dict):
            text = f"{resume.get('started')}, {_kv(resume.get('run'))}, source {_git_text(resume.get('git'))}"
            items.append((f"resume {k}", text))
    rows = "".join(f"<b>{escape(k)}</b><span>{_value(v)}</span>" for k, v in items)
    return f'<div class="kv">{rows}</div>'


def seed_ranges(seeds: Any) -> str:
    """``10000-10019, 10030`` for a list of integer seeds ("none recorded" without any)."""
    if not isinstance(seeds, list | tuple) or not seeds:
        return "none recorded"
    values = sorted({int(s) for s in seeds})
    parts, first = [], values[0]
    for prev, cur in zip(values, [*values[1:], None], strict=True):
        if cur is None or cur != prev + 1:
            parts.append(str(first) if first == prev else f"{first}-{prev}")
            first = cur
    return ", ".join(parts)


def _value(v: Any) -> str:
    if v is None:
        return '<span class="none">null</span>'
    if isinstance(v, dict):
        return escape(_kv(v))
    if isinstance(v, bool):
        return "true" if v else "false"
    return f"<code>{escape(str(v))}</code>" if isinstance(v, str) and ("/" in v or len(v) > 40) else escape(str(v))


def _kv(value: Any) -> str:
    if not isinstance(value, dict):
        return str(value)
    return ", ".join(f"{k}={v}" for k, v in value.items())


def _git_text(git: Any) -> str:
    if not isinstance(git, dict):
        return "not a git checkout"
    return f"{str(git.get('commit'))[:12]}{' (dirty: uncommitted changes)' if git.get('dirty') else ''}"


def _get(data: Any, key: str) -> Any:
    return data.get(key) if isinstance(data, Mapping) else None
