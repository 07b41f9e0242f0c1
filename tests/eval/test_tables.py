"""The paper-shaped tables (`eval/tables.py`) from real summaries: every format carries the same numbers."""

from __future__ import annotations

import csv
import io

from harnesswam.eval.metrics import by_family
from harnesswam.eval.tables import Row, Table
from harnesswam.types import EpisodeResult, ExitStatus

FAMILY = {"t/a": "transfer", "t/b": "occlusion"}.__getitem__


def _r(task: str, stages: list[bool], method: str, ablation: str = "") -> EpisodeResult:
    status = ExitStatus.SUCCESS if all(stages) else ExitStatus.FAILURE
    return EpisodeResult(task, 0, method, ablation, status, "", {f"s{i}": v for i, v in enumerate(stages)}, 1, 1.0,
                         0, 0, 0)  # fmt: skip


def _table() -> Table:
    results = [
        _r("t/a", [True, True], "harnesswam"),
        _r("t/a", [True, False], "harnesswam"),
        _r("t/b", [True, True], "harnesswam"),
        _r("t/a", [False, False], "static-plan"),
    ]
    rows = [Row("WAM + Static Plan", "static-plan"), Row("HarnessWAM", "harnesswam"), Row("w/o recovery", "harnesswam",
            "wo-recovery")]  # fmt: skip
    return Table.of("Main", by_family(results, FAMILY), ["transfer", "occlusion"], rows)


def test_markdown_rows_cells_and_missing_cells() -> None:
    md = _table().markdown().splitlines()
    assert md[2] == (
        "| method | Transfer SR_task | Transfer SR_sub | Occlusion SR_task | Occlusion SR_sub | Average SR_task "
        "| Average SR_sub |"
    )
    harness = next(line for line in md if line.startswith("| HarnessWAM"))
    cells = [c.strip() for c in harness.strip("|").split("|")]
    assert cells[0] == "HarnessWAM (n=3)"
    assert cells[1].startswith("50.0 [") and cells[2].startswith("75.0 [") and cells[3].startswith("100.0 [")
    assert cells[5].startswith("66.7 [") and cells[6].startswith("83.3 [")
    static = next(line for line in md if line.startswith("| WAM + Static Plan"))
    assert " - |" in static  # no occlusion episodes: undefined, not 0
    assert next(line for line in md if line.startswith("| w/o recovery")).count(" - ") == 6


def test_latex_is_booktabs_and_escapes_labels() -> None:
    tex = _table().latex()
    assert tex.startswith(r"\begin{tabular}{l|cccccc}") and r"\toprule" in tex and r"\bottomrule" in tex
    assert r"\cmidrule(lr){2-3}\cmidrule(lr){4-5}\cmidrule(lr){6-7}" in tex
    assert r"HarnessWAM & 50.0\,{\scriptsize[" in tex and "WAM + Static Plan & 0.0" in tex
    assert r"& --" in tex


def test_csv_has_one_line_per_cell_with_the_interval() -> None:
    rows = list(csv.DictReader(io.StringIO(_table().csv())))
    assert len(rows) == 3 * 3 * 2
    cell = next(r for r in rows if r["row"] == "HarnessWAM" and r["family"] == "all" and r["metric"] == "sr_task")
    assert float(cell["value"]) == 2 / 3 and cell["n"] == "3" and 0 < float(cell["low"]) < 2 / 3 < float(cell["high"])
    empty = next(r for r in rows if r["row"] == "w/o recovery" and r["family"] == "all" and r["metric"] == "sr_sub")
    assert empty["value"] == "" and empty["n"] == "0"


def _libero(index: int, stages: list[bool], sr_rc: float, method: str = "harnesswam") -> EpisodeResult:
    labels = () if method == "whole-task" else ("oracle-perception", "oracle-progress")
    return EpisodeResult(f"libero/libero_10-{index}", 10000, method, "", ExitStatus.FAILURE, "",
                         {f"s{i}": v for i, v in enumerate(stages)}, 10, 1.0, 0, 0, 0, None, labels,
                         {"sr_rc": sr_rc})  # fmt: skip


def test_libero_tables_add_sr_rc_per_task_and_name_the_labels() -> None:
    from harnesswam.eval.report import tables

    results = [
        _libero(10, [True, True], 1.0),
        _libero(4, [True, False], 0.5),
        _libero(4, [False, False], 0.0, "whole-task"),
    ]
    table = tables(results, ["harnesswam", "whole-task"], [])["main"]
    assert table.columns == ("libero_10-4", "libero_10-10", "all")  # task order, not text order
    md = table.markdown().splitlines()
    assert "Libero_10-4 SR_RC" in md[2] and "Average SR_RC" in md[2]
    harness = next(line for line in md if line.startswith("| HarnessWAM"))
    assert harness.startswith("| HarnessWAM [oracle-perception, oracle-progress] (n=2)")
    cells = [c.strip() for c in harness.strip("|").split("|")][1:]
    assert cells[:3] == ["0.0 [0.0, 79.3]", "50.0 [5.5, 94.5]", "50.0 [5.5, 94.5]"]  # task 4: SR_task, SR_sub, SR_RC
    assert cells[-1].startswith("75.0 ")  # SR_RC pooled over both tasks
    whole = next(line for line in md if line.startswith("| WAM + Whole Task"))
    assert "[" not in whole.split("(n=")[0]  # no Task Manager, no progress signal: no label
    assert table.latex().count(r"\mathrm{RC}") == 3


def test_a_tabletop_table_has_no_sr_rc_column() -> None:
    assert "SR_RC" not in _table().markdown()
