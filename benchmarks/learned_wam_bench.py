"""CPU latency of one learned-WAM inference (`LearnedWAM.infer`: one observation in, one H-action chunk out), in
one run: median and p99 over the timed calls, printed as JSON. No target is documented, so it always exits 0.

Without --ckpt it times a freshly initialised network of the default config (the latency depends on the
architecture, not on the weights), with a random prompt embedding so MiniLM need not load.

    .venv/bin/python benchmarks/learned_wam_bench.py [--ckpt PATH] [--threads 1] [--iters 200] [--size 64]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np


def main() -> int:
    """Print the figures as JSON; return 0."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ckpt", default=None, help="checkpoint written by train-wam (default: a fresh network)")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (1: best on a shared CPU)")
    parser.add_argument("--iters", type=int, default=200, help="timed calls")
    parser.add_argument("--size", type=int, default=64, help="camera image size in pixels")
    args = parser.parse_args()

    import torch

    from harnesswam.types import Observation
    from harnesswam.wam.learned.policy import LearnedWAM

    torch.set_num_threads(args.threads)
    if args.ckpt is not None:
        wam = LearnedWAM.load(args.ckpt)
        prompt = wam.checkpoint.vocab[0]
    else:
        wam, prompt = _fresh()
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (8, args.size, args.size, 3), dtype=np.uint8)
    wam.reset(prompt)
    times = []
    for i in range(10 + args.iters):
        obs = Observation(frames[i % 8], frames[(i + 1) % 8], np.zeros(7), 1.0, i)
        t = time.perf_counter()
        wam.infer(obs)
        if i >= 10:  # warm-up calls fill the context and the allocator
            times.append(1000.0 * (time.perf_counter() - t))
    times.sort()
    meta = wam.metadata
    print(
        json.dumps(
            {
                "checkpoint": args.ckpt or "fresh default config",
                "parameters": wam.checkpoint.net.n_parameters(),
                "context": meta["context"],
                "horizon": meta["action_horizon"],
                "image_size": args.size,
                "threads": args.threads,
                "infer_ms_median": round(statistics.median(times), 2),
                "infer_ms_p99": round(times[min(len(times) - 1, int(0.99 * len(times)))], 2),
                "per_action_ms_median": round(statistics.median(times) / meta["action_horizon"], 3),
            },
            indent=2,
        )
    )
    return 0


def _fresh():
    import torch

    from harnesswam.envs.tabletop.scene import JOINT_LIMITS
    from harnesswam.progress.text import MINILM_DIM
    from harnesswam.wam.learned.checkpoint import LoadedWAM
    from harnesswam.wam.learned.data import Conditioning
    from harnesswam.wam.learned.model import LearnedWAMConfig, LearnedWAMNet
    from harnesswam.wam.learned.policy import LearnedWAM

    torch.manual_seed(0)
    net = LearnedWAMNet(LearnedWAMConfig(joint_limits=tuple(JOINT_LIMITS))).eval()
    table = torch.nn.functional.normalize(torch.randn(1, MINILM_DIM), dim=1)
    prompt = "press the button"
    return LearnedWAM(LoadedWAM(net, Conditioning.SKILL, (prompt,), table, {})), prompt


if __name__ == "__main__":
    raise SystemExit(main())
