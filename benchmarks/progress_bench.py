"""Median CPU latency of one progress estimate (batch 1, L = 5, two 256x256 views), measured in one run.

Prints three figures: ``estimate`` encodes all 2 x L frames of the window; ``push`` is the streaming form the
runtime uses (a rolling feature cache, so only the newest frame pair is encoded per step, on TorchScript traces);
``push_eager`` is the same call on the eager module (``trace=False``), so the traces' gain is measured in one run.

    .venv/bin/python benchmarks/progress_bench.py [--ckpt PATH] [--threads 1] [--iters 200]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

import numpy as np


def _median_ms(fn, iters: int, warmup: int = 10) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(iters):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1000.0 * statistics.median(times)


TARGET_MS = 15.0  # docs/progress.md: both calls within 15 ms


def main() -> int:
    """Print the figures as JSON; return the exit code: 1 if a median misses the 15 ms target."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ckpt", default=None, help="checkpoint (default: the shipped tabletop checkpoint)")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (1: best on a shared CPU)")
    parser.add_argument("--iters", type=int, default=200, help="timed calls per figure")
    parser.add_argument("--size", type=int, default=256, help="camera image size in pixels")
    args = parser.parse_args()

    import torch

    from harnesswam.progress.estimator import ProgressEstimator
    from harnesswam.types import Observation

    torch.set_num_threads(args.threads)
    est = ProgressEstimator.load(args.ckpt)
    prompt = est.config.vocab[0]
    rng = np.random.default_rng(0)
    window = rng.integers(0, 256, size=(est.window, 2, args.size, args.size, 3), dtype=np.uint8)
    obs = Observation(agent_rgb=window[0, 0], wrist_rgb=window[0, 1], q=np.zeros(7), u=1.0, step=0)
    est.text_input([prompt])  # prompt embedding is cached per skill, as in the runtime
    estimate_ms = _median_ms(lambda: est.estimate(window, prompt), args.iters)
    est.reset(prompt)
    push_ms = _median_ms(lambda: est.push(obs), args.iters)
    eager = ProgressEstimator.load(args.ckpt, trace=False)
    eager.reset(prompt)
    push_eager_ms = _median_ms(lambda: eager.push(obs), args.iters)
    cfg = est.config
    print(
        json.dumps(
            {
                "encoder": cfg.encoder.kind.value,
                "image_size": cfg.encoder.image_size,
                "text": cfg.text.value,
                "threads": args.threads,
                "camera_size": args.size,
                "window": cfg.window,
                "estimate_ms_median": round(estimate_ms, 2),
                "push_ms_median": round(push_ms, 2),
                "push_eager_ms_median": round(push_eager_ms, 2),
                "target_ms": TARGET_MS,
                "meets_target": max(estimate_ms, push_ms) <= TARGET_MS,
            }
        )
    )
    missed = [name for name, ms in (("estimate", estimate_ms), ("push", push_ms)) if ms > TARGET_MS]
    for name in missed:
        print(f"{name} MISSES the {TARGET_MS:.0f} ms target", file=sys.stderr)
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
