"""The harness's own share of episode wall time: everything but simulation, WAM, progress model and Task Manager.

    MUJOCO_GL=egl .venv/bin/python benchmarks/overhead.py [--tasks ID,ID] [--seeds 7100] [--image-size 256]
        [--out DIR] [--threads 1] [--no-progress] [--traces DIR]

Runs the full method (`preset("harnesswam")`) on each (task, seed) on the real simulator, as `tm_calls.py` does
(embedded reasoner, scripted executor with its default failures, shipped progress estimator), each episode writing
its JSONL trace to disk, and reads the wall time per part from the trace's `episode_end.time`: `sim` (stepping and
rendering), `wam`, `progress`, `manager`, `recovery` (the drive back, which is simulation) and `harness` (what is
left: the loop, event detection, decisions' bookkeeping, trace writing). `run_episode` counts the env's reset
(building the scene and rendering the first views) as `sim`; column `reset` shows it (the time before the
``episode_start`` record). Two shares are printed per episode and pooled (sum over episodes of the overhead / sum
of `total`):

- `timer`: the trace's `harness` part;
- `strict`: that plus the Task Manager's time outside its reasoner's inference (the `manager` part minus the
  `latency_s` of the episode's `call` records: storing keyframes, applying decisions, recording calls).

Target (issue 11): the pooled strict share <= 2 %. Exits 1 when it is missed. `--traces DIR` reads the traces
already in DIR (e.g. the ones `tm_calls.py --out DIR` wrote) instead of running episodes; only full-method traces
(`episode_start.ablation` empty) are counted.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from tm_calls import Runner, add_episode_options, episode_plan, machine, run_all

TARGET = 0.02


def shares(records: list[dict[str, Any]]) -> dict[str, float]:
    """Seconds per part of one episode trace, with the reasoner's inference and the two overhead measures."""
    end = next(r for r in reversed(records) if r["kind"] == "episode_end")
    time_ = end["time"]
    inference = sum(r["call"]["latency_s"] for r in records if r["kind"] == "call")
    bookkeeping = max(0.0, time_["manager"] - inference)
    reset = records[0]["t"]  # the clock ran from the Trace's making to episode_start: the env's reset (in sim)
    own = time_["harness"]
    return {**time_, "reset": reset, "inference": inference, "timer": own, "strict": own + bookkeeping}


def main() -> int:
    """Run (or read) the episodes, print the shares; return 1 if the pooled strict share misses the target."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_episode_options(parser)
    parser.add_argument("--traces", default=None, help="read the full-method traces in DIR instead of running")
    parser.set_defaults(seeds="7100")
    args = parser.parse_args()

    from harnesswam.runtime.trace import read_trace

    t0 = time.perf_counter()
    if args.traces:
        paths = sorted(Path(args.traces).glob("*.trace.jsonl"))
        traces = [
            (p.name.removesuffix(".trace.jsonl"), records)
            for p in paths
            if not (records := read_trace(p))[0].get("ablation")
        ]
        if not traces:
            raise SystemExit(f"no full-method trace (*.trace.jsonl, ablation empty) in {args.traces}")
        print(f"{len(traces)} full-method traces read from {args.traces}")
    else:
        tasks, seeds, out = episode_plan(args)
        print(
            f"preset harnesswam, {len(tasks)} tasks x seeds {seeds}, {args.image_size} px, embedded reasoner, scripted "
            f"executor with its default failures, shipped progress estimator, torch threads {args.threads}; traces "
            f"written to {out}"
        )
        runner = Runner(args.image_size, out, args.threads)
        try:
            runs = run_all(runner, [(t, s, "harnesswam") for t in tasks for s in seeds], not args.no_progress)
        finally:
            runner.close()
        traces = [(f"{r.task.removeprefix('tabletop/')} s{r.seed}", r.records) for r in runs]
    print(f"machine: {machine()}\n")

    parts = ("reset", "sim", "wam", "progress", "manager", "inference", "recovery", "timer", "strict", "total")
    print("| episode | steps | " + " | ".join(f"{p} s" for p in parts) + " | timer share | strict share |")
    print("|---|---|" + "---|" * (len(parts) + 2))
    pooled = dict.fromkeys(parts, 0.0)
    for name, records in traces:
        s = shares(records)
        for p in parts:
            pooled[p] += s[p]
        cells = " | ".join(f"{s[p]:.3f}" for p in parts)
        print(
            f"| {name} | {records[-1]['step']} | {cells} | {100 * s['timer'] / s['total']:.2f} % | "
            f"{100 * s['strict'] / s['total']:.2f} % |"
        )
    timer, strict = pooled["timer"] / pooled["total"], pooled["strict"] / pooled["total"]
    print(
        f"\npooled over {len(traces)} episodes ({pooled['total']:.0f} s of episodes, {time.perf_counter() - t0:.0f} s "
        f"in all): timer share {100 * timer:.2f} %, strict share {100 * strict:.2f} % (target <= {100 * TARGET:.0f} %)"
    )
    print("target met" if strict <= TARGET else f"MISSED: strict share {100 * strict:.2f} % > {100 * TARGET:.0f} %")
    return 0 if strict <= TARGET else 1


if __name__ == "__main__":
    sys.exit(main())
