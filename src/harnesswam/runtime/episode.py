"""One scored episode: reset the env, run the harness, ask the judge, write exactly one `EpisodeResult`.

The judge (simulator truth: the stage predicates psi) is read only here, after the loop, and never reaches it.
The result is built in ``finally``, so an episode whose components raised still yields one record (status
error) and a trace that ends with ``episode_end`` and ``result`` records.
"""

from __future__ import annotations

import time
from pathlib import Path

from harnesswam.envs.base import Env, EpisodeJudge
from harnesswam.runtime.harness import Harness
from harnesswam.types import EpisodeResult, ExitStatus
from harnesswam.wam.base import WAM


def run_episode(
    env: Env,
    judge: EpisodeJudge,
    wam: WAM,
    harness: Harness,
    seed: int,
    method: str = "harnesswam",
    labels: tuple[str, ...] = (),
) -> EpisodeResult:
    """Run one episode of `env` at `seed` under `harness` and score it with `judge`; `labels` say what produced
    the result where it is not the default (oracle perception, an oracle progress signal). A judge with a
    `metrics()` method (LIBERO's: SR_RC) adds its scores to the result."""
    t0 = time.perf_counter()
    outcome, started, stopped = None, False, ""
    try:
        with harness.trace.timer.part("sim"):  # building the scene and rendering the first views
            obs = env.reset(seed=seed)
        started = True
        outcome = harness.run(env, wam, obs)
    except BaseException as exc:  # recorded in the result, then raised on
        stopped = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
        raise
    finally:
        verdict = judge.verdict()
        metrics = getattr(judge, "metrics", None)
        status = outcome.status if outcome is not None else ExitStatus.ERROR
        result = EpisodeResult(
            task=env.task_id,
            seed=seed,
            method=method,
            ablation=harness.config.ablation,
            status=status,
            reason=outcome.reason if outcome is not None else _why_not(started, stopped),
            stages=dict(zip(verdict.names, verdict.stages, strict=True)),
            steps=outcome.steps if outcome is not None else 0,
            wall_time=time.perf_counter() - t0,
            manager_calls=outcome.manager_calls if outcome is not None else 0,
            recoveries=outcome.recoveries if outcome is not None else 0,
            replans=outcome.replans if outcome is not None else 0,
            trace=str(harness.trace.path) if harness.trace.path is not None else None,
            labels=labels,
            metrics=metrics() if metrics is not None else {},
        )
        harness.trace.write("result", result.steps, result=result.to_json())
        harness.trace.close()
    return result


def trace_path(out: str | Path, task: str, seed: int, method: str, ablation: str) -> Path:
    """Where an episode's trace goes under `out`: one file per (task, seed, method, ablation)."""
    name = f"{task.replace('/', '__')}__s{seed}__{method}{'__' + ablation if ablation else ''}.trace.jsonl"
    return Path(out) / name


def _why_not(started: bool, stopped: str) -> str:
    """The reason of an episode the loop did not return from."""
    if not started:
        return f"the episode did not start (reset failed: {stopped or 'unknown'})"
    return f"the episode was stopped ({stopped})"
