"""The evaluation's HTML report (`eval/html.py`) and manifest (`eval/manifest.py`): one real episode and its trace
from `harnesswam eval` (the simulator at 64 px, WAM + Whole Task on the shortest task) among crafted results; the
page's rows, intervals, charts, links and escaping, the manifest's round trip and the refusal of a resume with other
options."""

from __future__ import annotations

import contextlib
import io
import json
import re
import subprocess
from pathlib import Path
from urllib.parse import unquote

import pytest

from cli_checks import one_line_error
from harnesswam.cli import main
from harnesswam.errors import UserError
from harnesswam.eval import manifest
from harnesswam.eval.episodes import EpisodeOptions, specs
from harnesswam.eval.html import REPORT, evaluation_html, seed_ranges, write_report
from harnesswam.eval.report import tables
from harnesswam.eval.store import ResultsLog
from harnesswam.runtime.episode import trace_path
from harnesswam.runtime.trace import read_trace
from harnesswam.types import EpisodeResult, ExitStatus
from harnesswam.viz.report import episode_html
from html_checks import Page

TASK = "tabletop/sequence-refill-v0"  # the shortest task
OTHER = "tabletop/transfer-bin-v0"
HOSTILE = '<script>alert("x")</script> & co'


def _crafted(
    task: str, seed: int, method: str, stages: list[bool], ablation: str = "", reason: str = ""
) -> EpisodeResult:
    status = ExitStatus.SUCCESS if all(stages) else ExitStatus.FAILURE
    named = {f"stage{i}": v for i, v in enumerate(stages)}
    return EpisodeResult(task, seed, method, ablation, status, reason, named, 100 + seed % 7, 2.5, 6, 1, 0)


@pytest.fixture(scope="module")
def evaluation(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[EpisodeResult]]:
    """An evaluation directory written by `harnesswam eval` (one real episode, its trace, manifest and report), with
    crafted episodes beside it: one whose trace is torn, some without a trace, one with hostile strings."""
    out = tmp_path_factory.mktemp("ev")
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = main(["eval", "--tasks", TASK, "--rollouts", "1", "--methods", "whole-task", "--image-size", "64",
                     "--out", str(out)])  # fmt: skip
    assert code == 0
    assert f"report: {out / REPORT}" in printed.getvalue() and (out / "evaluation.json").is_file()
    (real,) = ResultsLog(out / "results.jsonl").read()
    assert real.trace is not None and Path(real.trace).is_file()
    first = Page((out / REPORT).read_text(encoding="utf-8"))
    assert [a["href"] for tag, a in first.tags if tag == "a"] == [f"episodes/{Path(real.trace).name[:-12]}.html"]
    results = [
        real,
        _crafted(TASK, 10_000, "harnesswam", [True, True, True]),
        _crafted(OTHER, 10_000, "harnesswam", [True, False]),
        _crafted(TASK, 10_000, "static-plan", [True, False, False]),
        _crafted(OTHER, 10_000, "oracle-upper-bound", [True, True]),
        _crafted(TASK, 10_000, "harnesswam", [False, False, True], "wo-recovery", reason=HOSTILE),
    ]
    torn = trace_path(out / "traces", TASK, 10_000, "static-plan", "")
    torn.write_text('{"kind": "episode_start", "step": 0', encoding="utf-8")
    return out, results


def _report(out: Path, results: list[EpisodeResult]) -> str:
    methods = ["whole-task", "static-plan", "harnesswam", "oracle-upper-bound"]
    path = write_report(out, results, tables(results, methods, ["wo-recovery"]), manifest.read(out / "evaluation.json"))
    assert path == out / REPORT
    return path.read_text(encoding="utf-8")


def test_the_page_holds_every_table_row_interval_and_episode(evaluation) -> None:
    out, results = evaluation
    html = _report(out, results)
    page = Page(html)
    text = " ".join(page.text)
    main_table = tables(results, ["whole-task", "static-plan", "harnesswam", "oracle-upper-bound"], ["wo-recovery"])
    for table in main_table.values():
        for i, row in enumerate(table.rows):
            assert row.label in text
            for family in table.columns:
                for metric in ("sr_task", "sr_sub"):
                    rate = table.cells[(i, family, metric)]
                    shown = "-" if rate.value is None else f"[{100 * rate.low:.1f}, {100 * rate.high:.1f}]"
                    assert shown in text, (row.label, family, metric)
    assert "Oracle (upper bound: privileged state)" in text and "an upper bound, not a method" in text
    assert ("tr", {"class": "upper"}) in page.tags
    episode_rows = re.findall(r"<tr><td>tabletop/[^<]*</td><td class=\"n\">(\d+)</td><td>([^<]*)</td>", html)
    assert sorted(episode_rows) == sorted((str(r.seed), r.method) for r in results)
    assert f"{results[0].steps}" in text and f"{results[0].wall_time:.1f} s" in text
    assert "script" not in {tag for tag, _ in page.tags} and "http" not in html.replace("http-equiv", "")


def test_a_chart_per_family_with_an_error_bar_per_rate(evaluation) -> None:
    out, results = evaluation
    page = Page(_report(out, results))
    charts = [a["aria-label"] for tag, a in page.tags if tag == "svg"]
    assert charts == [f"SR_task and SR_sub per method, {f}" for f in ("Transfer", "Sequence", "Average")]
    bars = [a for tag, a in page.tags if tag == "rect"]
    errors = [a for tag, a in page.tags if tag == "line" and a.get("class") == "err"]
    # five rows (whole task, static plan, HarnessWAM, oracle, w/o recovery): 2 with transfer episodes, 4 with sequence
    assert len(bars) == 2 * (2 + 4 + 5) and len(errors) == 3 * len(bars)
    tips = " ".join(page.text)
    assert "HarnessWAM · SR_task 50.0 [" in tips and "n = 2" in tips and "no episodes" in tips


def test_each_episode_links_to_its_own_report_and_bad_traces_give_no_link(evaluation) -> None:
    out, results = evaluation
    page = Page(_report(out, results))
    links = [a["href"] for tag, a in page.tags if tag == "a"]
    assert len(links) == 1  # only the real episode has a readable trace
    target = out / unquote(links[0])
    assert target.is_file() and target.parent == out / "episodes"
    assert target.read_text(encoding="utf-8") == episode_html(read_trace(results[0].trace))
    text = " ".join(page.text)
    assert text.count("no trace") == 4 and text.count("unreadable trace") == 1
    (why,) = [a["title"] for tag, a in page.tags if tag == "span" and "not a JSON object" in a.get("title", "")]
    assert "static-plan.trace.jsonl:1" in why


def test_every_string_is_escaped(evaluation) -> None:
    out, results = evaluation
    hostile = [*results, _crafted(TASK, 7, HOSTILE, [True])]
    stored = manifest.read(out / "evaluation.json") | {"platform": HOSTILE}
    html = evaluation_html([], tables(hostile, ["harnesswam"], []), stored)
    html += _report(out, hostile)
    assert "<script" not in html and HOSTILE not in html
    assert "&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt; &amp; co" in html
    Page(html.split("</html>")[0] + "</html>")


def test_the_manifest_round_trips_and_keeps_its_start_on_resume(tmp_path: Path) -> None:
    plan = specs([TASK], [10_000, 10_001], ["harnesswam"], ["wo-recovery"])
    config = manifest.resolved_config(plan, EpisodeOptions(image_size=128), None, range(2000, 2003))
    written = manifest.start(tmp_path, config, {"executor": "process", "workers": 2}, resume=False)
    assert manifest.read(tmp_path / "evaluation.json") == written
    assert written["config"]["seeds"] == {"harnesswam": [10_000, 10_001], "harnesswam/wo-recovery": [10_000, 10_001]}
    assert written["config"]["episode"]["image_size"] == 128
    assert written["config"]["progress_checkpoint"]["training_seeds"] == [2000, 2001, 2002]
    assert len(written["config"]["progress_checkpoint"]["sha256"]) == 64
    import numpy

    assert written["versions"]["numpy"] == numpy.__version__ and set(written["versions"]) == set(manifest.PACKAGES)
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(manifest.__file__).parent, capture_output=True,
                          text=True).stdout.strip()  # fmt: skip
    assert written["git"]["commit"] == head and isinstance(written["git"]["dirty"], bool)
    assert manifest.git_revision(tmp_path) is None  # not a git checkout: null, not an error
    again = manifest.start(tmp_path, config, {"executor": "local", "workers": 1}, resume=True)
    assert again["started"] == written["started"] and again["run"] == written["run"]
    assert again["resumes"][0]["run"] == {"executor": "local", "workers": 1}
    changed = manifest.resolved_config(plan, EpisodeOptions(image_size=256), None, range(2000, 2003))
    with pytest.raises(UserError, match=r"config\.episode\.image_size = 128, this run has 256"):
        manifest.start(tmp_path, changed, {}, resume=True)
    assert manifest.read(tmp_path / "evaluation.json") == again


def test_a_new_evaluation_does_not_replace_the_manifest_of_held_results(evaluation, tmp_path: Path) -> None:
    _, results = evaluation
    with ResultsLog(tmp_path / "results.jsonl") as log:
        log.append(results[1])
    other = manifest.resolved_config(specs([OTHER], [10_000], ["harnesswam"]), EpisodeOptions(), None, None)
    with pytest.raises(UserError, match="holds episodes of another evaluation"):
        manifest.start(tmp_path, other, {}, resume=True)
    assert not (tmp_path / "evaluation.json").exists()
    config = manifest.resolved_config(specs([TASK], [10_000], ["harnesswam"]), EpisodeOptions(), None, None)
    first = manifest.start(tmp_path, config, {}, resume=True)  # held results without a manifest get one
    assert first["resumes"] == [] and first["config"] == config
    before = (tmp_path / "evaluation.json").read_bytes()
    with pytest.raises(UserError, match="already holds 1 episode"):
        manifest.start(tmp_path, config, {}, resume=False)
    assert (tmp_path / "evaluation.json").read_bytes() == before
    (tmp_path / "evaluation.json").write_text('{"format": "other"}', encoding="utf-8")
    with pytest.raises(UserError, match=r"not a harnesswam\.evaluation/v1 manifest"):
        manifest.read(tmp_path / "evaluation.json")


def test_the_command_refuses_a_resume_with_other_options_before_any_episode(tmp_path: Path, capsys) -> None:
    from harnesswam.progress.checkpoint import load_checkpoint

    plan = specs([TASK], [10_000], ["whole-task"])
    config = manifest.resolved_config(plan, EpisodeOptions(), None, load_checkpoint(None).training_seeds)
    manifest.start(tmp_path, config, {"executor": "local", "workers": 2}, resume=False)
    base = ["eval", "--tasks", TASK, "--methods", "whole-task", "--out", str(tmp_path), "--resume"]
    assert main([*base, "--rollouts", "2"]) == 2
    one_line_error(capsys, "config.rollouts.whole-task = 1, this run has 2", "evaluation.json")
    assert main([*base, "--rollouts", "1", "--failures", "off"]) == 2
    one_line_error(capsys, "config.episode.failures = true, this run has false")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["evaluation.json"]


def test_eval_report_rebuilds_the_tables_and_the_page(evaluation, tmp_path: Path, capsys) -> None:
    out, results = evaluation
    assert main(["eval-report", "--out", str(tmp_path)]) == 2
    one_line_error(capsys, "no results.jsonl")
    with ResultsLog(tmp_path / "results.jsonl") as log:
        for r in results:
            log.append(r)
    assert main(["eval-report", "--out", str(tmp_path)]) == 0  # no manifest: the rows the results hold
    printed = capsys.readouterr().out
    assert f"report: {tmp_path / REPORT}" in printed and "| HarnessWAM (n=2)" in printed
    assert {"main.md", "main.tex", "main.csv", "ablations.csv"} <= {p.name for p in (tmp_path / "tables").iterdir()}
    assert "No manifest" in (tmp_path / REPORT).read_text(encoding="utf-8")
    (tmp_path / "evaluation.json").write_bytes((out / "evaluation.json").read_bytes())
    assert main(["eval-report", "--out", str(tmp_path)]) == 0
    page = (tmp_path / REPORT).read_text(encoding="utf-8")
    stored = json.loads((out / "evaluation.json").read_text(encoding="utf-8"))
    assert stored["config"]["progress_checkpoint"]["sha256"] in page and stored["started"] in page


def test_seed_ranges() -> None:
    assert seed_ranges([10_002, 10_000, 10_001, 10_005]) == "10000-10002, 10005"
    assert seed_ranges([7]) == "7" and seed_ranges(None) == "none recorded" and seed_ranges([]) == "none recorded"


def test_a_progress_signal_that_is_no_estimator_records_no_checkpoint() -> None:
    # LIBERO's labelled oracle progress: the manifest names the signal, not the tabletop checkpoint it never loads
    plan = specs(["libero/libero_10-3"], [10_000], ["harnesswam"])
    config = manifest.resolved_config(plan, EpisodeOptions(), None, None, "oracle-progress")
    assert config["progress_checkpoint"] is None and config["progress_signal"] == "oracle-progress"
    page = evaluation_html([], {}, {"format": manifest.FORMAT, "config": config})
    assert "oracle-progress (no estimator, no checkpoint)" in page and "tabletop.pt" not in page
    assert "progress_signal" not in manifest.resolved_config(plan, EpisodeOptions(), None, None)
