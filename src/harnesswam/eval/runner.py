"""The evaluation runner: every episode of an evaluation, run once, appended to the results log as it finishes.

`evaluate(specs, options, out)` runs each `EpisodeSpec` through `episodes.run_one` (serially, or on a pool of
worker processes that each build their own env and renderer) and appends each `EpisodeResult` to
``out/results.jsonl`` (`store.ResultsLog`: durable, so SIGKILL at any moment loses no finished episode). With
`resume`, the episodes the log already holds are skipped; an episode that was running when the process died is
run again from its start. Traces go to ``out/traces/``.

Matched conditions: every method and ablation gets the same (task, seed) pairs (`episodes.specs`), hence the same
initial states, executor failures, observations and budgets. Evaluation seeds must be disjoint from the seeds of
the demonstrations the progress estimator was trained on; `check_seeds` refuses an overlap.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import sys
from collections.abc import Sequence
from pathlib import Path

from harnesswam.errors import UserError
from harnesswam.eval.episodes import EpisodeOptions, EpisodeSpec, check_pair, run_one
from harnesswam.eval.store import Key, ResultsLog
from harnesswam.types import EpisodeResult

EXECUTORS = ("local", "process")
RESULTS = "results.jsonl"
TRACES = "traces"


def key(spec: EpisodeSpec) -> Key:
    return (spec.task, spec.seed, spec.method, spec.ablation)


def check_seeds(seeds: Sequence[int], training: Sequence[int] | None, what: str = "the progress estimator") -> None:
    """Refuse evaluation seeds that the estimator's training demonstrations used."""
    overlap = sorted(set(seeds) & set(training or ()))
    if overlap:
        shown = ", ".join(map(str, overlap[:5])) + (", ..." if len(overlap) > 5 else "")
        raise UserError(
            f"evaluation seeds overlap the seeds of the demonstrations {what} was trained on ({shown}; it used "
            f"{min(training)}-{max(training)}): choose a --seed-start past them"
        )


def evaluate(
    specs: Sequence[EpisodeSpec],
    options: EpisodeOptions,
    out: str | Path,
    *,
    executor: str = "local",
    workers: int = 1,
    resume: bool = False,
    show_progress: bool = True,
) -> list[EpisodeResult]:
    """Run the episodes of `specs` that the log does not hold; return every result of `specs`, in spec order."""
    if executor not in EXECUTORS:
        raise UserError(f"unknown executor {executor!r}; choose one of {', '.join(EXECUTORS)}")
    if type(workers) is not int or workers < 1:
        raise UserError(f"workers must be a positive integer, got {workers!r}")
    if len({key(s) for s in specs}) != len(specs):
        raise UserError("the evaluation lists an episode twice")
    for spec in specs:
        check_pair(spec, options)
    out = Path(out)
    log = ResultsLog(out / RESULTS)
    held = log.done()
    if held and not resume:
        raise UserError(f"{out / RESULTS} already holds {len(held)} episode(s): pass --resume to continue it")
    wanted = {key(s) for s in specs}
    if held - wanted:
        extra = sorted(held - wanted)[0]
        raise UserError(f"{out / RESULTS} holds episodes of another evaluation (e.g. {extra}); use a new --out")
    todo = [s for s in specs if key(s) not in held]
    (out / TRACES).mkdir(parents=True, exist_ok=True)
    options = _with_traces(options, out / TRACES)
    from tqdm import tqdm

    bar = tqdm(total=len(specs), initial=len(specs) - len(todo), desc="eval", unit="episode", file=sys.stderr,
               disable=not show_progress)  # fmt: skip
    try:
        with log:
            if executor == "local" or workers == 1:
                for spec in todo:
                    bar.set_postfix_str(f"{spec.method} {spec.task} s{spec.seed}", refresh=False)
                    log.append(run_one(spec, options))
                    bar.update()
            else:
                _pool(todo, options, workers, log, bar)
    finally:
        bar.close()
    results = {(r.task, r.seed, r.method, r.ablation): r for r in log.read()}
    return [results[key(s)] for s in specs]


def _pool(todo: Sequence[EpisodeSpec], options: EpisodeOptions, workers: int, log: ResultsLog, bar) -> None:
    """Run `todo` on `workers` fresh processes (spawned: each builds its own renderer), appending as they end."""
    context = multiprocessing.get_context("spawn")
    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        futures = {pool.submit(_run_json, spec, options): spec for spec in todo}
        try:
            for future in cf.as_completed(futures):
                log.append(EpisodeResult.from_json(future.result()))
                bar.update()
        except BaseException:
            for future in futures:
                future.cancel()
            raise


def _run_json(spec: EpisodeSpec, options: EpisodeOptions) -> dict:
    """`run_one` in a worker; the result crosses back as its JSON record."""
    return run_one(spec, options).to_json()


def _with_traces(options: EpisodeOptions, trace_dir: Path) -> EpisodeOptions:
    import dataclasses

    return dataclasses.replace(options, trace_dir=trace_dir, monitors=())
