"""Our reader on a dataset written by LeRobot's own writer (tests/data/lerobot_tiny, made by
`tools/lerobot_interop.py write`: LeRobotDataset.create, add_frame, save_episode, finalize, then subtasks added
as LeRobot's SARM annotator adds them). The frames here are the script's `tiny_frame`, restated."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from harnesswam.data import stats as S
from harnesswam.data.lerobot import AGENT_KEY, STATE_KEY, LeRobotDataset, Segment

ROOT = Path(__file__).parent / "lerobot_tiny"
SIZE, LENGTHS = 32, (8, 6)
TASKS = ("put the red cube in the bowl", "press the button")
SEGMENTS = (
    (Segment("pick up the red cube", 0, 3), Segment("place the red cube in the bowl", 4, 7)),
    (Segment("press the button", 0, 5),),
)


def tiny_frame(ep: int, t: int) -> dict[str, np.ndarray]:
    agent = np.full((SIZE, SIZE, 3), (60 + 40 * ep, 120, 180 - 40 * ep), np.uint8)
    agent[8:16, 3 * t : 3 * t + 8] = (230, 30, 30)
    state = (ep * 10 + t + np.arange(8) / 10).astype(np.float32)
    return {"agent": agent, "wrist": np.ascontiguousarray(agent[::-1]), "state": state, "action": state + 0.5}


def test_our_reader_loads_lerobots_dataset_frames_state_actions_and_segments() -> None:
    ds = LeRobotDataset(ROOT)
    assert ds.fps == 10 and ds.info["codebase_version"] == "v3.0" and len(ds) == 2
    assert ds.subtask_ends == "exclusive", "LeRobot's annotations carry subtask_end_times"
    for ep, length in enumerate(LENGTHS):
        meta = ds.episodes[ep]
        assert (meta.index, meta.length, meta.task, meta.segments) == (ep, length, TASKS[ep], SEGMENTS[ep])
        got = ds.load_episode(ep)
        want = [tiny_frame(ep, t) for t in range(length)]
        np.testing.assert_array_equal(got.state, np.stack([w["state"] for w in want]))
        np.testing.assert_array_equal(got.action, np.stack([w["action"] for w in want]))
        for decoded, key in ((got.agent, "agent"), (got.wrist, "wrist")):
            original = np.stack([w[key] for w in want])
            err = np.abs(decoded.astype(int) - original)
            assert decoded.shape == original.shape and err.mean() < 6.0, (ep, key, err.mean())  # LeRobot: CRF 30
            for t in range(1, length - 1):  # aligned: each frame is closest to its own original
                assert err[t].mean() < np.abs(decoded[t].astype(int) - original[t + 1]).mean()
    assert ds.tasks() == dict(enumerate(TASKS))


def test_our_statistics_equal_the_ones_lerobots_writer_stored() -> None:
    stored = json.loads((ROOT / "meta" / "stats.json").read_text())
    eps = pq.read_table(ROOT / "meta/episodes/chunk-000/file-000.parquet").to_pydict()
    states, images = [], []
    for ep, length in enumerate(LENGTHS):
        frames = [tiny_frame(ep, t) for t in range(length)]
        states.append(S.vector_stats(np.stack([f["state"] for f in frames])))
        picked = S.sample_indices(length)
        images.append(S.image_stats(np.sum([S.channel_counts(frames[t]["agent"]) for t in picked], 0), len(picked)))
        for k, v in states[-1].items():
            np.testing.assert_allclose(eps[f"stats/{STATE_KEY}/{k}"][ep], v, rtol=1e-6, err_msg=k)
        for k in ("min", "max", "mean", "count", *S.QUANTILE_KEYS):  # LeRobot's image std wraps in uint8
            np.testing.assert_allclose(eps[f"stats/{AGENT_KEY}/{k}"][ep], images[-1][k], rtol=1e-9, err_msg=k)
    for want, key, keys in ((states, STATE_KEY, None), (images, AGENT_KEY, ("min", "max", "mean", "count"))):
        total = S.running_aggregate(want)
        for k in keys or total:
            np.testing.assert_allclose(stored[key][k], total[k], rtol=1e-6, err_msg=(key, k))
        for k in S.QUANTILE_KEYS:
            np.testing.assert_allclose(stored[key][k], total[k], rtol=1e-6, err_msg=(key, k))
