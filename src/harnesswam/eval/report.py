"""The tables an evaluation writes: the main table (methods x families) and the ablation table, each as Markdown,
LaTeX and CSV under ``out/tables/`` (`eval/tables.py`), from the results log alone."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from harnesswam.eval.metrics import by_family
from harnesswam.eval.tables import METRICS, SR_RC, Row, Table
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


def libero_family(task: str) -> str:
    """A LIBERO task is its own column (``libero/libero_10-3`` -> ``libero_10-3``)."""
    return task.removeprefix("libero/")


def tables(
    results: Sequence[EpisodeResult], methods: Sequence[str], ablations: Sequence[str], family_of=None
) -> dict[str, Table]:
    """The main table (and the ablation table when there are ablations) of `results`: per tabletop family, or for
    LIBERO results per task with SR_RC beside SR_task and SR_sub. A row's label names the labels its episodes
    carry (``[oracle-perception, oracle-progress]``)."""
    from harnesswam.eval.episodes import is_libero

    libero = bool(results) and all(is_libero(r.task) for r in results)
    if family_of is None:
        family_of = libero_family if libero else tabletop_family
    present = {family_of(r.task) for r in results}
    if libero:
        families = sorted(present, key=lambda f: (f.rpartition("-")[0], int(f.rpartition("-")[2])))
        metrics, title = (*METRICS, SR_RC), "Main results (LIBERO)"
    else:
        from harnesswam.envs.tabletop.spec import FAMILIES

        families, metrics, title = [f for f in FAMILIES if f in present], METRICS, "Main results"
    summaries = by_family(results, family_of)
    tags: dict[tuple[str, str], set[str]] = {}
    for r in results:
        tags.setdefault((r.method, r.ablation), set()).update(r.labels)

    def row(label: str, method: str, ablation: str = "") -> Row:
        extra = sorted(tags.get((method, ablation), ()))
        return Row(f"{label} [{', '.join(extra)}]" if extra else label, method, ablation)

    rows = [row(label, m) for m, label in METHOD_ROWS.items() if m in methods]
    out = {"main": Table.of(title, summaries, families, rows, metrics)}
    if ablations:
        rows = [row("HarnessWAM", "harnesswam")] + [
            row(label, "harnesswam", a) for a, label in ABLATION_ROWS.items() if a in ablations
        ]
        out["ablations"] = Table.of("Ablations", summaries, families, rows, metrics)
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
