"""The paper's result tables from evaluation summaries, as Markdown, LaTeX (booktabs) and CSV.

A table has one row per method (or ablation) and, per task family and for the average over every episode (the
pooled "Average" column of the paper's tables), the SR_task and SR_sub columns; each cell is a percentage with its
95 % Wilson interval. A row with no episodes in a family shows ``-``. The oracle's row always carries its
upper-bound label (`baselines.method_label`).
"""

from __future__ import annotations

import csv
import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from harnesswam.eval.metrics import Rate, Summary

METRICS = (  # (Summary attribute, plain name, LaTeX)
    ("sr_task", "SR_task", r"$\mathrm{SR}_{\mathrm{task}}$"),
    ("sr_sub", "SR_sub", r"$\mathrm{SR}_{\mathrm{sub}}$"),
)
SR_RC = ("sr_rc", "SR_RC", r"$\mathrm{SR}_{\mathrm{RC}}$")  # LIBERO's tables add RoboCerebra's metric
AVERAGE = "all"


@dataclass(frozen=True)
class Row:
    """One table row: its label and the (method, ablation) whose episodes it shows."""

    label: str
    method: str
    ablation: str = ""


@dataclass(frozen=True)
class Table:
    """Rows x (families + average) x (SR_task, SR_sub)."""

    title: str
    families: tuple[str, ...]
    rows: tuple[Row, ...]
    cells: Mapping[tuple[int, str, str], Rate]  # (row index, family or "all", metric) -> rate
    metrics: tuple[tuple[str, str, str], ...] = METRICS

    @classmethod
    def of(
        cls,
        title: str,
        summaries: Mapping[tuple[str, str, str], Summary],
        families: Sequence[str],
        rows: Sequence[Row],
        metrics: Sequence[tuple[str, str, str]] = METRICS,
    ) -> Table:
        cells = {}
        for i, row in enumerate(rows):
            for family in (*families, AVERAGE):
                summary = summaries.get((row.method, row.ablation, family)) or Summary.of([])
                for metric, _, _ in metrics:
                    cells[(i, family, metric)] = getattr(summary, metric) or Rate.of(0, 0)
        return cls(title, tuple(families), tuple(rows), cells, tuple(metrics))

    @property
    def columns(self) -> tuple[str, ...]:
        return (*self.families, AVERAGE)

    def markdown(self) -> str:
        head = ["method"] + [f"{_name(f)} {short}" for f in self.columns for _, short, _ in self.metrics]
        lines = [f"**{self.title}** (%, 95 % Wilson interval; n = episodes per cell)", ""]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for i, row in enumerate(self.rows):
            cells = [self._cell(i, f, m).percent() for f in self.columns for m, _, _ in self.metrics]
            n = self.cells[(i, AVERAGE, "sr_task")].n
            lines.append("| " + " | ".join([f"{row.label} (n={n})", *cells]) + " |")
        return "\n".join(lines) + "\n"

    def latex(self) -> str:
        k = len(self.columns)
        out = [r"\begin{tabular}{l|" + "c" * len(self.metrics) * k + "}", r"\toprule"]
        out.append(
            r"\multirow{2}{*}{\textbf{Method}} & "
            + " & ".join(rf"\multicolumn{{{len(self.metrics)}}}{{c}}{{\textbf{{{_name(f)}}}}}" for f in self.columns)
            + r" \\"
        )
        w = len(self.metrics)
        out.append("".join(rf"\cmidrule(lr){{{2 + w * j}-{1 + w * (j + 1)}}}" for j in range(k)))
        out.append(" & " + " & ".join(tex for _ in self.columns for _, _, tex in self.metrics) + r" \\")
        out.append(r"\midrule")
        for i, row in enumerate(self.rows):
            cells = [_latex_rate(self._cell(i, f, m)) for f in self.columns for m, _, _ in self.metrics]
            out.append(" & ".join([_latex_escape(row.label), *cells]) + r" \\")
        out += [r"\bottomrule", r"\end{tabular}"]
        return "\n".join(out) + "\n"

    def csv(self) -> str:
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(["row", "method", "ablation", "family", "metric", "value", "low", "high", "n"])
        for i, row in enumerate(self.rows):
            for f in self.columns:
                for m, _, _ in self.metrics:
                    r = self._cell(i, f, m)
                    value = "" if r.value is None else repr(r.value)  # full precision: CSV is for machines
                    bounds = [repr(r.low), repr(r.high)]
                    writer.writerow([row.label, row.method, row.ablation, f, m, value, *bounds, r.n])
        return buffer.getvalue()

    def _cell(self, i: int, family: str, metric: str) -> Rate:
        return self.cells[(i, family, metric)]


def _name(family: str) -> str:
    return "Average" if family == AVERAGE else family.capitalize()


def _latex_rate(rate: Rate) -> str:
    if rate.value is None:
        return "--"
    return rf"{100 * rate.value:.1f}\,{{\scriptsize[{100 * rate.low:.0f}, {100 * rate.high:.0f}]}}"


def _latex_escape(text: str) -> str:
    for a, b in (("\\", r"\textbackslash{}"), ("&", r"\&"), ("%", r"\%"), ("_", r"\_"), ("#", r"\#"), ("$", r"\$")):
        text = text.replace(a, b)
    return text
