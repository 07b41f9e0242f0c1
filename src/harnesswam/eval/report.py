"""The tables an evaluation writes: the main table (methods x families) and the ablation table, each as Markdown,
LaTeX and CSV under ``out/tables/`` (`eval/tables.py`), from the results log alone."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from harnesswam.eval.metrics import by_family
from harnesswam.eval.tables import Row, Table
from harnesswam.manager.reasoners.base import ORACLE_METHOD
from harnesswam.types import EpisodeResult

METHOD_ROWS = {  # method -> its row label, in the paper's order
    "whole-task": "WAM + Whole Task",
    "static-plan": "WAM + Static Plan",
    "harnesswam": "HarnessWAM",
    ORACLE_METHOD: "Oracle (upper bound: privileged state)",
}
ABLATION_ROWS = {  # the paper's ablation table
    "wo-task-state": "w/o task state",
    "wo-projection": "w/o executable projection",
    "wo-progress-events": "w/o progress events",
    "progress-only": "progress-only switching",
    "wo-recovery": "w/o recovery",
}


def tabletop_family(task: str) -> str:
    from harnesswam.envs.tabletop.tasks import get_task

    return get_task(task).family


def tables(
    results: Sequence[EpisodeResult], methods: Sequence[str], ablations: Sequence[str], family_of=tabletop_family
) -> dict[str, Table]:
    """The main table (and the ablation table when there are ablations) of `results`."""
    from harnesswam.envs.tabletop.spec import FAMILIES

    present = {family_of(r.task) for r in results}
    families = [f for f in FAMILIES if f in present]
    summaries = by_family(results, family_of)
    rows = [Row(label, m) for m, label in METHOD_ROWS.items() if m in methods]
    out = {"main": Table.of("Main results", summaries, families, rows)}
    if ablations:
        rows = [Row("HarnessWAM", "harnesswam")] + [
            Row(label, "harnesswam", a) for a, label in ABLATION_ROWS.items() if a in ablations
        ]
        out["ablations"] = Table.of("Ablations", summaries, families, rows)
    return out


def write_tables(
    results: Sequence[EpisodeResult], out: Path, methods: Sequence[str], ablations: Sequence[str]
) -> dict[str, Path]:
    """Write each table as .md, .tex and .csv under out/tables/ (atomically); return name -> path."""
    from harnesswam._io import atomic_write_bytes

    written = {}
    (out / "tables").mkdir(parents=True, exist_ok=True)
    for name, table in tables(results, methods, ablations).items():
        for ext, text in (("md", table.markdown()), ("tex", table.latex()), ("csv", table.csv())):
            path = out / "tables" / f"{name}.{ext}"
            written[path.name] = atomic_write_bytes(path, text.encode("utf-8"), force=True)
    return written
