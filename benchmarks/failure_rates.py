"""Failure rates of the scripted executor in full reference episodes with the DEFAULT FailureConfig.

    .venv/bin/python benchmarks/failure_rates.py [--seeds 3] [--tasks ID,ID] [--retries 2]

Runs the reference decomposition of every task (or --tasks) on seeds 0..S-1, render off, with failures on and
the same retries as demonstrations. Per failure kind it prints the configured rate, the measured rate
(injected failures / attempts of the skills the kind applies to), its 95 % Wilson interval, and the number of
spontaneous (non-injected) failures seen on those skills; precondition failures are counted on their own.
Attempts cut off by the step cap or the task budget are not counted (their outcome is unknown).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter

from harnesswam.eval.metrics import wilson

KIND_OPS = {"missed_grasp": ("pick",), "drop": ("place",), "partial_open": ("open",), "stall": None}  # None: any
CUT = ("timeout", "budget")


def main() -> int:
    """Print the table; return the exit code: 1 if a configured rate lies outside its 95 % interval or a skill
    failed with a physical kind that was not injected."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3, help="seeds 0..S-1 per task")
    parser.add_argument("--tasks", default="", help="comma-separated task ids (default: every registered task)")
    parser.add_argument("--retries", type=int, default=2, help="retries of a failed skill (demos use 2)")
    args = parser.parse_args()

    from harnesswam.envs.tabletop.executor import FailureConfig
    from harnesswam.envs.tabletop.rollout import run_episode
    from harnesswam.envs.tabletop.tasks import TASKS, get_task

    config = FailureConfig()
    ids = [get_task(t.strip()).id for t in args.tasks.split(",") if t.strip()] or list(TASKS)
    by_op, injected, spontaneous, cut, precondition = Counter(), Counter(), Counter(), 0, 0
    complete, t0, where = 0, time.perf_counter(), []
    for task_id in ids:
        for seed in range(args.seeds):
            result = run_episode(task_id, seed, failures=config, retries=args.retries)
            complete += result.success
            for seg in result.segments:
                if seg.outcome in CUT:
                    cut += 1
                    continue
                by_op[seg.op] += 1
                if seg.injected:
                    injected[seg.outcome] += 1
                elif seg.outcome == "precondition":
                    precondition += 1
                    where.append(f"{task_id} seed {seed}: {seg.prompt!r} -> precondition")
                elif seg.outcome != "success":
                    spontaneous[(seg.op, seg.outcome)] += 1
                    where.append(f"{task_id} seed {seed}: {seg.prompt!r} -> {seg.outcome}")
    episodes = len(ids) * args.seeds
    print(
        f"{episodes} episodes ({len(ids)} tasks x {args.seeds} seeds), default FailureConfig, retries "
        f"{args.retries}, render off: {complete}/{episodes} complete, {time.perf_counter() - t0:.0f} s"
    )
    print(
        f"skill attempts by op: {', '.join(f'{op} {n}' for op, n in sorted(by_op.items()))}; "
        f"{cut} cut off by the step cap or budget"
    )
    print()
    print("| kind | skills | configured | injected / attempts | measured | 95 % CI | spontaneous |")
    print("|---|---|---|---|---|---|---|")
    missed = []
    for kind, ops in KIND_OPS.items():
        n = sum(c for op, c in by_op.items() if ops is None or op in ops)
        k = injected[kind]
        lo, hi = wilson(k, n)
        if not lo <= getattr(config, kind) <= hi:
            missed.append(f"{kind}: configured {getattr(config, kind):.2f} outside {lo:.3f}-{hi:.3f}")
        spont = sum(c for (op, _), c in spontaneous.items() if ops is None or op in ops)
        print(
            f"| `{kind}` | {', '.join(ops) if ops else 'any'} | {getattr(config, kind):.2f} | {k} / {n} | "
            f"{k / n if n else float('nan'):.3f} | {lo:.3f}–{hi:.3f} | {spont} |"
        )
    print()
    listing = ", ".join(f"{op}: {kind} x{c}" for (op, kind), c in sorted(spontaneous.items())) or "none"
    print(
        f"spontaneous (non-injected) failures with a physical kind: {listing}; precondition failures (the "
        f"world did not allow the skill, e.g. after an earlier skill ran out of retries): {precondition}"
    )
    for line in where:
        print(f"  {line}")
    if spontaneous:
        missed.append(f"{sum(spontaneous.values())} spontaneous failures")
    print(f"MISSES: {'; '.join(missed)}" if missed else "meets every target")
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
