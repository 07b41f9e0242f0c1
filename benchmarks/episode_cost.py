"""Where an evaluation episode's wall time goes, per part, and what the full-suite evaluation costs.

    MUJOCO_GL=egl .venv/bin/python benchmarks/episode_cost.py [--tasks ID,ID] [--seed 10000]
        [--methods harnesswam,static-plan,whole-task,oracle-upper-bound] [--sizes 256/256,128/256] [--speedup 1.8]
        [--ablation-rollouts 10]

Runs each (task, method) once per resolution setting ``STREAM/VIEW`` (every step's camera resolution / the Task
Manager's view resolution; `eval.episodes.EpisodeOptions`), in this one process, through the same
`eval.episodes.build` + `runtime.episode.run_episode` that `harnesswam eval` runs, after one warm-up episode (the
imports and the estimator's load are paid once per worker, not per episode). Parts, in seconds per episode:
physics (simulation, the recovery drive included), render (both cameras, both resolutions: the env's own
count), wam, progress (the progress model), manager (the Task Manager) and harness (the rest: loop, events,
trace writing).

The projection: the full-suite evaluation of issue 12 (every task, 20 rollouts for each of the four methods and
`--ablation-rollouts` (10) for each of the five ablations of HarnessWAM, which cost what HarnessWAM does; the four
methods' share alone is printed too) from the mean episode time of
each method over the sampled tasks, on 2 workers at `--speedup` (what `eval_throughput.py` measures). Target: the
projection of the last setting <= 2 hours; exits 1 when it is missed. The default tasks are one per family.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")

DEFAULT_TASKS = (
    "tabletop/transfer-bin-v0",
    "tabletop/occlusion-search-v0",
    "tabletop/counting-press-v0",
    "tabletop/sequence-chain-v0",
)
METHODS = "harnesswam,static-plan,whole-task,oracle-upper-bound"
PARTS = ("physics", "render", "wam", "progress", "manager", "harness", "total")
TARGET_HOURS = 2.0
ROLLOUTS, ABLATION_ROLLOUTS, N_ABLATIONS, N_TASKS = 20, 10, 5, 17


def episode_cost(task: str, seed: int, method: str, stream: int, view: int) -> dict[str, float]:
    """Run one episode; its seconds per part, and its steps."""
    from harnesswam.eval.episodes import EpisodeOptions, EpisodeSpec, build
    from harnesswam.runtime.episode import run_episode

    options = EpisodeOptions(image_size=stream, view_size=view, keyframe_size=0)
    built = build(EpisodeSpec(task, seed, method), options)
    try:
        result = run_episode(built.episode.env, built.episode.judge, built.wam, built.runner, seed, method)
        spent = built.runner.trace.timer.summary()
        render = built.episode.privileged.render_seconds
    finally:
        built.close()
    physics = spent["sim"] + spent["recovery"] - render
    return {
        "physics": physics,
        "render": render,
        **{k: spent[k] for k in ("wam", "progress", "manager", "harness", "total")},
        "steps": result.steps,
        "success": float(result.success),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default=",".join(DEFAULT_TASKS))
    parser.add_argument("--seed", type=int, default=10_000)
    parser.add_argument("--methods", default=METHODS)
    parser.add_argument("--sizes", default="256/256,128/256", help="STREAM/VIEW settings, comma-separated")
    parser.add_argument("--speedup", type=float, default=1.8, help="2-worker speed-up assumed by the projection")
    parser.add_argument("--ablation-rollouts", type=int, default=ABLATION_ROLLOUTS, help="rollouts per ablation")
    args = parser.parse_args()
    tasks, methods = args.tasks.split(","), args.methods.split(",")
    sizes = [tuple(int(v) for v in s.split("/")) for s in args.sizes.split(",")]

    t0 = time.perf_counter()
    episode_cost(tasks[0], args.seed, "harnesswam", *sizes[-1])  # warm-up: imports, the estimator's load
    print(f"load {os.getloadavg()[0]:.1f} at start; {len(tasks)} tasks x {len(methods)} methods, seed {args.seed}")
    projections = []
    for stream, view in sizes:
        print(f"\nstream {stream} px, views {view} px: seconds per episode")
        print(f"{'method':<20} {'task':<30} " + " ".join(f"{p:>8}" for p in PARTS) + f" {'steps':>6} {'ms/step':>8}")
        per_method = {}
        for method in methods:
            rows = []
            for task in tasks:
                row = episode_cost(task, args.seed, method, stream, view)
                rows.append(row)
                print(f"{method:<20} {task.split('/')[-1]:<30} " + " ".join(f"{row[p]:8.2f}" for p in PARTS)
                      + f" {row['steps']:6d} {1000 * row['total'] / max(1, row['steps']):8.1f}")  # fmt: skip
            mean = {p: sum(r[p] for r in rows) / len(rows) for p in (*PARTS, "steps")}
            per_method[method] = mean
            share = " ".join(f"{p} {100 * mean[p] / mean['total']:.0f}%" for p in PARTS[:-1])
            print(f"{method:<20} {'mean':<30} " + " ".join(f"{mean[p]:8.2f}" for p in PARTS) + f"  ({share})")
        harness = per_method.get("harnesswam", {}).get("total", 0.0)
        methods_serial = sum(m["total"] for m in per_method.values()) * N_TASKS * ROLLOUTS
        serial = methods_serial + harness * N_TASKS * args.ablation_rollouts * N_ABLATIONS
        hours = serial / args.speedup / 3600
        projections.append(hours)
        print(f"projected full suite ({', '.join(per_method)} x {N_TASKS} tasks x {ROLLOUTS} + {N_ABLATIONS} "
              f"ablations x {args.ablation_rollouts}): {serial / 3600:.2f} h serial, {hours:.2f} h on 2 workers at "
              f"speed-up {args.speedup} (the methods alone: {methods_serial / args.speedup / 3600:.2f} h)")  # fmt: skip
    if len(projections) > 1:
        print(f"\nratio last / first setting: {projections[-1] / projections[0]:.3f}")
    met = projections[-1] <= TARGET_HOURS
    print(f"target: full suite <= {TARGET_HOURS:.0f} h on 2 workers: {'met' if met else 'MISSED'} "
          f"({projections[-1]:.2f} h); load {os.getloadavg()[0]:.1f} at end; "
          f"{time.perf_counter() - t0:.0f} s")  # fmt: skip
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())
