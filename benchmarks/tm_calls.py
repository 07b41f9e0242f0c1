"""Event-driven versus fixed-interval Task Manager calls on the same seeds: calls per episode and their ratio.

    MUJOCO_GL=egl .venv/bin/python benchmarks/tm_calls.py [--tasks ID,ID] [--seeds 7100,7101,7102]
        [--image-size 256] [--out DIR] [--threads 1] [--no-progress] [--traces DIR]

Each (task, seed) is run twice on the real simulator, with the embedded reasoner, the scripted executor with its
default failures (seeded with the episode seed, as the env) and the shipped progress estimator: the full method
(`preset("harnesswam")`, the Task Manager asked at progress events) and `preset("wo-progress-events")` (asked every
`periodic_steps` control steps, the preset's own value). Counted: Task Manager calls, every call the loop makes to
the Task Manager (initialize, plan, acquire, decide, observe, verify_goal: the trace's `episode_end.calls`); the
decide calls at events are shown on their own. SR_task is the judge's (every stage predicate holds at the end,
whatever the loop's own exit status), with a 95 % Wilson interval. Everything is read off the episode traces, so
`--traces DIR` recomputes the figures from the traces of an earlier run (its --out) without running. Target
(issue 11): mean calls event-driven / fixed-interval <= 0.25, and no loss of SR_task (event-driven successes >=
fixed-interval successes on the same (task, seed) pairs). Exits 1 when it is missed. Seeds 2000-2099 are the
progress checkpoint's demonstrations and are refused.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harnesswam.eval.metrics import wilson

DEFAULT_TASKS = (  # one per family
    "tabletop/transfer-bin-v0",
    "tabletop/occlusion-search-v0",
    "tabletop/counting-press-v0",
    "tabletop/sequence-first-back-v0",
)
DEFAULT_SEEDS = (7100, 7101, 7102)
TARGET_RATIO = 0.25
METHODS = {"event-driven": "harnesswam", "fixed-interval": "wo-progress-events"}  # label -> harness preset


def add_episode_options(parser: argparse.ArgumentParser) -> None:
    """The options shared by the runtime benchmarks (this one and overhead.py)."""
    parser.add_argument("--tasks", default=",".join(DEFAULT_TASKS), help="comma-separated task ids")
    parser.add_argument("--seeds", default=",".join(map(str, DEFAULT_SEEDS)), help="comma-separated episode seeds")
    parser.add_argument("--image-size", type=int, default=256, help="camera image size in pixels")
    parser.add_argument("--out", default=None, help="directory for the episode traces (default: a new temp dir)")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (1: best on a shared CPU)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def episode_plan(args: argparse.Namespace) -> tuple[list[str], list[int], Path]:
    """Tasks, seeds and the trace directory from the options; `SystemExit(2)` naming what is wrong."""
    from harnesswam.envs.tabletop.tasks import get_task

    tasks = [get_task(t.strip()).id for t in args.tasks.split(",") if t.strip()]
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    except ValueError:
        raise SystemExit(f"--seeds must be comma-separated integers, got {args.seeds!r}") from None
    if not tasks or not seeds:
        raise SystemExit("--tasks and --seeds must each name at least one")
    if any(2000 <= s <= 2099 for s in seeds):
        raise SystemExit("seeds 2000-2099 are the progress checkpoint's demonstrations; choose others")
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="harnesswam-bench-"))
    out.mkdir(parents=True, exist_ok=True)
    return tasks, seeds, out


@dataclass(frozen=True)
class Run:
    """One scored episode and its trace (the one `Row.of` and `overhead.py` read)."""

    task: str
    seed: int
    preset: str
    result: Any  # harnesswam.types.EpisodeResult
    records: list[dict[str, Any]]  # the trace


class Runner:
    """Runs episodes of the embedded stack on the real simulator, one env per task, traces written under `out`."""

    def __init__(self, image_size: int, out: Path, threads: int) -> None:
        import torch

        from harnesswam.progress.estimator import ProgressEstimator

        torch.set_num_threads(threads)
        self.image_size, self.out = image_size, out
        self.estimator = ProgressEstimator.load()
        self._episodes: dict[str, Any] = {}

    def run(self, task: str, seed: int, preset_name: str) -> Run:
        from harnesswam.envs.tabletop.calibration import tabletop_calibration
        from harnesswam.envs.tabletop.env import make_tabletop
        from harnesswam.envs.tabletop.executor import ScriptedExecutor
        from harnesswam.manager.manager import TaskManager
        from harnesswam.manager.perception.perceiver import TabletopPerceiver
        from harnesswam.manager.reasoners.embedded import EmbeddedReasoner
        from harnesswam.runtime.config import preset
        from harnesswam.runtime.episode import run_episode, trace_path
        from harnesswam.runtime.harness import Harness
        from harnesswam.runtime.trace import Trace, read_trace
        from harnesswam.skills.capabilities import CapabilityProfile

        if task not in self._episodes:
            self._episodes[task] = make_tabletop(task, render=True, image_size=self.image_size)
        ep, config = self._episodes[task], preset(preset_name)
        path = trace_path(self.out, task, seed, "harnesswam", config.ablation)
        if path.exists():
            raise SystemExit(f"{path} exists (traces are never overwritten); give another --out")
        manager = TaskManager(EmbeddedReasoner(TabletopPerceiver(tabletop_calibration())))
        harness = Harness(manager, self.estimator, CapabilityProfile.scripted_tabletop(), config, Trace(path))
        result = run_episode(ep.env, ep.judge, ScriptedExecutor(ep.privileged, seed=seed), harness, seed)
        return Run(task, seed, preset_name, result, read_trace(path))

    def close(self) -> None:
        for ep in self._episodes.values():
            ep.close()


def run_all(runner: Runner, jobs: list[tuple[str, int, str]], show: bool) -> list[Run]:
    """Every (task, seed, preset) job, with a progress bar over episodes."""
    from tqdm import tqdm

    runs = []
    with tqdm(jobs, desc="episodes", unit="episode", disable=not show, file=sys.stderr) as bar:
        for task, seed, name in bar:
            bar.set_postfix_str(f"{task.removeprefix('tabletop/')} s{seed} {name}")
            runs.append(runner.run(task, seed, name))
    return runs


def machine() -> str:
    """The load average and core count, for the figures' context."""
    one, five, fifteen = os.getloadavg()
    return f"{os.cpu_count()} cores, load average {one:.2f} / {five:.2f} / {fifteen:.2f} (1 / 5 / 15 min)"


@dataclass(frozen=True)
class Row:
    """What this benchmark reads off one episode trace."""

    task: str
    seed: int
    ablation: str  # "" for the full method
    calls: int  # Task Manager calls (episode_end.calls)
    at_events: int  # decide calls at events (decision records)
    steps: int
    sr_task: bool  # the judge's: every stage predicate holds
    status: str  # the loop's exit status

    @classmethod
    def of(cls, records: list[dict[str, Any]], where: str = "trace") -> Row:
        result = next((r["result"] for r in reversed(records) if r["kind"] == "result"), None)
        end = next((r for r in reversed(records) if r["kind"] == "episode_end"), None)
        if result is None or end is None:
            raise SystemExit(f"{where}: no episode_end and result records (the episode did not finish)")
        decisions = sum(1 for r in records if r["kind"] == "decision")
        stages = result["stages"]
        return cls(result["task"], result["seed"], result["ablation"], end["calls"], decisions, result["steps"],
                   bool(stages) and all(stages.values()), result["status"])  # fmt: skip


def read_rows(directory: str) -> list[Row]:
    """The rows of the event-driven and fixed-interval traces in `directory` (others are left out)."""
    from harnesswam.runtime.config import preset
    from harnesswam.runtime.trace import read_trace

    wanted = {preset(name).ablation for name in METHODS.values()}
    rows = [Row.of(read_trace(p), str(p)) for p in sorted(Path(directory).glob("*.trace.jsonl"))]
    rows = [r for r in rows if r.ablation in wanted]
    if not rows:
        raise SystemExit(f"no trace of {sorted(METHODS.values())} (*.trace.jsonl) in {directory}")
    return rows


def main() -> int:
    """Run (or read) the episodes, print the table and the totals; return 1 if the target is missed."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_episode_options(parser)
    parser.add_argument("--traces", default=None, help="read the traces in DIR (a run's --out) instead of running")
    args = parser.parse_args()

    from harnesswam.runtime.config import preset

    every = preset(METHODS["fixed-interval"]).periodic_steps
    print(
        f"Task Manager calls per episode: event-driven (preset harnesswam: at progress events) vs fixed-interval "
        f"(preset wo-progress-events: every periodic_steps = {every} control steps, the preset's value)\n"
        f"counted: every call of the loop to the Task Manager (initialize, plan, acquire, decide, observe, "
        f"verify_goal; episode_end.calls); 'at events' = decide calls at events (decision records); SR_task = the "
        f"judge's stage predicates all hold"
    )
    t0 = time.perf_counter()
    if args.traces:
        rows = read_rows(args.traces)
        print(f"{len(rows)} traces read from {args.traces}")
    else:
        tasks, seeds, out = episode_plan(args)
        print(
            f"{len(tasks)} tasks x seeds {seeds}, {args.image_size} px, embedded reasoner, scripted executor with its "
            f"default failures, shipped progress estimator, torch threads {args.threads}; traces in {out}"
        )
        runner = Runner(args.image_size, out, args.threads)
        try:
            jobs = [(task, seed, name) for task in tasks for seed in seeds for name in METHODS.values()]
            rows = [Row.of(r.records) for r in run_all(runner, jobs, not args.no_progress)]
        finally:
            runner.close()
    print(f"machine: {machine()}\n")

    label = {preset(name).ablation: lab for lab, name in METHODS.items()}
    print("| task | seed | method | calls | at events | steps | SR_task | status |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r.task.removeprefix('tabletop/')} | {r.seed} | {label[r.ablation]} | {r.calls} | {r.at_events} | "
            f"{r.steps} | {int(r.sr_task)} | {r.status} |"
        )
    by = {(label[r.ablation], r.task, r.seed): r for r in rows}
    pairs = sorted({(t, s) for (_, t, s) in by if all((lab, t, s) in by for lab in METHODS)})
    if not pairs:
        raise SystemExit("no (task, seed) was run with both methods")
    n, mean, wins = len(pairs), {}, {}
    for lab in METHODS:
        mine = [by[(lab, t, s)] for t, s in pairs]
        mean[lab] = sum(r.calls for r in mine) / n
        wins[lab] = sum(r.sr_task for r in mine)
    ratio = mean["event-driven"] / mean["fixed-interval"] if mean["fixed-interval"] else float("inf")
    print(f"\n{n} (task, seed) pairs run with both methods; {time.perf_counter() - t0:.0f} s")
    for lab in METHODS:
        lo, hi = wilson(wins[lab], n)
        print(
            f"{lab:>14}: {mean[lab]:.1f} Task Manager calls per episode, SR_task {wins[lab]}/{n} = "
            f"{wins[lab] / n:.2f} (95 % Wilson interval {lo:.2f}-{hi:.2f})"
        )
    print(f"ratio of mean calls, event-driven / fixed-interval: {ratio:.3f} (target <= {TARGET_RATIO})")
    missed = []
    if ratio > TARGET_RATIO:
        missed.append(f"ratio {ratio:.3f} > {TARGET_RATIO}")
    if wins["event-driven"] < wins["fixed-interval"]:
        missed.append(f"SR_task lost: {wins['event-driven']} < {wins['fixed-interval']} successes")
    print(f"MISSED: {'; '.join(missed)}" if missed else "target met")
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
