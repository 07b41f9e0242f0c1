"""Interop with the real LeRobot package, both ways (run with a Python that has ``lerobot``; not part of the tests).

    python tools/lerobot_interop.py check DATASET   # a `harnesswam demos` dataset, read with LeRobot's LeRobotDataset
    python tools/lerobot_interop.py write OUT       # a tiny dataset from LeRobot's own writer (tests/data/lerobot_tiny)

Run with ``PYTHONPATH=src`` so ``harnesswam`` (our reader, for the frames compared both ways) is importable; it
needs only numpy, pyarrow and imageio-ffmpeg besides. ``check`` prints a short report and exits 1 on a mismatch.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

SARM_COLUMNS = (
    "subtask_names",
    "subtask_start_times",
    "subtask_end_times",
    "subtask_start_frames",
    "subtask_end_frames",
)
TINY_FPS, TINY_SIZE, TINY_LENGTHS = 10, 32, (8, 6)
TINY_TASKS = ("put the red cube in the bowl", "press the button")
TINY_SUBTASKS = (
    (("pick up the red cube", 0, 4), ("place the red cube in the bowl", 4, 8)),
    (("press the button", 0, 6),),
)


def tiny_frame(ep: int, t: int) -> dict[str, np.ndarray]:
    """Frame t of tiny episode ep: flat colours with a bright square moving right; state/action from (ep, t)."""
    agent = np.full((TINY_SIZE, TINY_SIZE, 3), (60 + 40 * ep, 120, 180 - 40 * ep), np.uint8)
    agent[8:16, 3 * t : 3 * t + 8] = (230, 30, 30)
    wrist = np.ascontiguousarray(agent[::-1])
    state = (ep * 10 + t + np.arange(8) / 10).astype(np.float32)
    return {"agent": agent, "wrist": wrist, "state": state, "action": state + np.float32(0.5)}


class Report:
    def __init__(self) -> None:
        self.failed = 0

    def line(self, ok: bool, what: str) -> None:
        self.failed += not ok
        print(f"{'ok  ' if ok else 'FAIL'} {what}")


def check(root: Path) -> int:
    from lerobot.datasets.compute_stats import aggregate_stats, get_feature_stats
    from lerobot.datasets.lerobot_dataset import LeRobotDataset as LeRobotsDataset
    from lerobot.policies.sarm.sarm_utils import find_stage_and_tau

    from harnesswam.data import stats as ours_stats
    from harnesswam.data.lerobot import LeRobotDataset

    report = Report()
    theirs = LeRobotsDataset("local/demos", root=root, video_backend="pyav")
    ours = LeRobotDataset(root)
    print(f"{root}: {theirs.meta.total_episodes} episodes, {theirs.meta.total_frames} frames, fps {theirs.fps}")
    report.line(len(theirs) == sum(e.length for e in ours.episodes), f"LeRobotDataset has {len(theirs)} frames")
    keys = (ours.agent_key, ours.wrist_key)
    episodes = theirs.meta.episodes
    per_episode: list[dict[str, dict[str, np.ndarray]]] = []
    worst_pixel = 0.0
    for ep in ours.episodes:
        start = int(episodes["dataset_from_index"][ep.index])
        items = [theirs[start + t] for t in range(ep.length)]
        mine = ours.load_episode(ep.index)
        state = np.stack([it["observation.state"].numpy() for it in items])
        action = np.stack([it["action"].numpy() for it in items])
        report.line(np.array_equal(state, mine.state), f"episode {ep.index}: observation.state identical")
        report.line(np.array_equal(action, mine.action), f"episode {ep.index}: action identical")
        stats: dict[str, dict[str, np.ndarray]] = {}
        for key, frames in zip(keys, (mine.agent, mine.wrist), strict=True):
            decoded = np.stack([(it[key].numpy() * 255).round().astype(np.uint8).transpose(1, 2, 0) for it in items])
            diff = np.abs(decoded.astype(int) - frames.astype(int))
            worst_pixel = max(worst_pixel, float(diff.mean()))
            report.line(
                diff.mean() < 1.0 and diff.max() <= 16,
                f"episode {ep.index} {key}: LeRobot (pyav) vs our (ffmpeg) decode, mean |d| {diff.mean():.3f}, "
                f"max {diff.max()} (of 255)",
            )
            picked = decoded[ours_stats.sample_indices(ep.length)].transpose(0, 3, 1, 2)
            s = get_feature_stats(picked, axis=(0, 2, 3), keepdims=True)
            stats[key] = {k: v if k == "count" else np.squeeze(v / 255.0, axis=0) for k, v in s.items()}
        for key, values in (("observation.state", state), ("action", action)):
            stats[key] = get_feature_stats(values, axis=0, keepdims=False)
        per_episode.append(stats)
    total = per_episode[0]
    for s in per_episode[1:]:
        total = aggregate_stats([total, s])
    meta = theirs.meta.stats
    for key in ("observation.state", "action"):
        for stat in ("min", "max", "mean", "std", *ours_stats.QUANTILE_KEYS):
            got = np.asarray(meta[key][stat])
            ok = got.shape == total[key][stat].shape and np.allclose(got, total[key][stat], rtol=1e-6, atol=1e-7)
            report.line(ok, f"stats {key} {stat}: as LeRobot computes it from the frames it loads, shape {got.shape}")
    for key in keys:
        for stat in ("min", "max", "mean", *ours_stats.QUANTILE_KEYS):
            got, want = np.asarray(meta[key][stat]), total[key][stat]
            err = float(np.abs(got - want).max())
            tol = 0.06 if stat in ("min", "max") else 0.02  # an extreme moves most under the codec
            report.line(got.shape == (3, 1, 1) and err < tol, f"stats {key} {stat}: within {err:.4f} (codec)")
    for ep in ours.episodes:
        names = list(episodes["subtask_names"][ep.index])
        starts, ends = list(episodes["subtask_start_frames"][ep.index]), list(episodes["subtask_end_frames"][ep.index])
        report.line(
            names == [s.prompt for s in ep.segments]
            and starts == [s.start for s in ep.segments]
            and ends == [s.end + 1 for s in ep.segments]
            and ends[:-1] == starts[1:]
            and ends[-1] == ep.length,
            f"episode {ep.index}: {len(names)} subtasks, each end the next start (SARM convention)",
        )
        sarm = [
            names[find_stage_and_tau(t, ep.length, names, starts, ends, names, {n: 1.0 for n in names})[0]]
            for t in range(ep.length)
        ]
        mine_names = [next(s.prompt for s in ep.segments if s.start <= t <= s.end) for t in range(ep.length)]
        # SARM gives a boundary frame (an end equal to the next start) to the earlier subtask; nothing else differs
        boundaries = {s.start for s, prev in zip(ep.segments[1:], ep.segments, strict=False) if s.prompt != prev.prompt}
        moved = {t for t in range(ep.length) if sarm[t] != mine_names[t]}
        report.line(moved == boundaries, f"episode {ep.index}: SARM's subtask of every frame ({len(moved)} boundaries)")
    print(f"{report.failed} mismatches")
    return 1 if report.failed else 0


def write(out: Path) -> int:
    import pandas as pd
    from lerobot.datasets.lerobot_dataset import LeRobotDataset as LeRobotsDataset
    from lerobot.datasets.utils import DEFAULT_EPISODES_PATH

    video = {"dtype": "video", "shape": (TINY_SIZE, TINY_SIZE, 3), "names": ["height", "width", "channels"]}
    names = [f"joint_{i}" for i in range(1, 8)] + ["gripper"]
    features = {
        "observation.images.agent": video,
        "observation.images.wrist": dict(video),
        "observation.state": {"dtype": "float32", "shape": (8,), "names": names},
        "action": {"dtype": "float32", "shape": (8,), "names": [f"{n}_target" for n in names]},
    }
    ds = LeRobotsDataset.create(
        "local/lerobot_tiny", fps=TINY_FPS, features=features, root=out, robot_type="synthetic", vcodec="h264"
    )
    for ep, (length, task) in enumerate(zip(TINY_LENGTHS, TINY_TASKS, strict=True)):
        for t in range(length):
            f = tiny_frame(ep, t)
            ds.add_frame(
                {
                    "observation.images.agent": f["agent"],
                    "observation.images.wrist": f["wrist"],
                    "observation.state": f["state"],
                    "action": f["action"],
                    "task": task,
                }
            )
        ds.save_episode()
    ds.finalize()
    # LeRobot's writer has no subtask argument: add the columns as the SARM annotator's save_annotations_to_dataset
    # does (times in seconds, frames int(time * fps), each end the next start; sparse_ prefixed plus legacy names)
    path = out / DEFAULT_EPISODES_PATH.format(chunk_index=0, file_index=0)
    df = pd.read_parquet(path)
    for col in SARM_COLUMNS:
        df[f"sparse_{col}"] = None
        df[col] = None
    for ep, subtasks in enumerate(TINY_SUBTASKS):
        starts = [s / TINY_FPS for _, s, _ in subtasks]
        ends = [e / TINY_FPS for _, _, e in subtasks]
        values = ([n for n, _, _ in subtasks], starts, ends, [int(s * TINY_FPS) for s in starts])
        values += ([int(e * TINY_FPS) for e in ends],)
        for col, value in zip(SARM_COLUMNS, values, strict=True):
            df.at[ep, f"sparse_{col}"] = value
            df.at[ep, col] = value
    df.to_parquet(path, engine="pyarrow", compression="snappy")
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    print(f"wrote {out}: {len(TINY_LENGTHS)} episodes, {sum(TINY_LENGTHS)} frames, {size} bytes")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("command", choices=("check", "write"))
    parser.add_argument("path", type=Path)
    args = parser.parse_args(argv)
    if args.command == "check":
        return check(args.path)
    if args.path.exists():
        print(f"{args.path} exists; remove it first", file=sys.stderr)
        return 2
    return write(args.path)


if __name__ == "__main__":
    sys.exit(main())
