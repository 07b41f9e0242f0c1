"""LeRobot v3.0 writer and reader: round trip of synthetic episodes, metadata, atomicity and reader errors."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from harnesswam.data.lerobot import (
    AGENT_KEY,
    WRIST_KEY,
    EpisodeFrames,
    LeRobotDataset,
    LeRobotWriter,
    Segment,
    read_video,
)
from harnesswam.errors import UserError

SIZE = 32


def synthetic_episode(length: int, seed: int) -> EpisodeFrames:
    """Flat-coloured scenes with a moving square, so each frame differs from its neighbours."""
    rng = np.random.default_rng(seed)
    agent = np.empty((length, SIZE, SIZE, 3), np.uint8)
    agent[:] = rng.integers(40, 200, size=3, dtype=np.uint8)
    for t in range(length):
        x = (3 * t) % (SIZE - 8)
        agent[t, 8:16, x : x + 8] = (230, 30, 30)
    wrist = np.ascontiguousarray(agent[:, ::-1])
    state = rng.normal(size=(length, 8)).astype(np.float32)
    action = rng.normal(size=(length, 8)).astype(np.float32)
    return EpisodeFrames(agent=agent, wrist=wrist, state=state, action=action)


EPISODES = [
    (
        "put the red cube in the bowl",
        synthetic_episode(23, 0),
        (Segment("pick up the red cube", 0, 10), Segment("place the red cube in the bowl", 11, 22, "drop")),
    ),
    ("press the button twice", synthetic_episode(12, 1), (Segment("press the button", 0, 11),)),
    ("put the red cube in the bowl", synthetic_episode(17, 2), ()),
]


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("lerobot") / "demo"
    with LeRobotWriter(root, image_size=(SIZE, SIZE)) as writer:
        for task, frames, segments in EPISODES:
            writer.add_episode(task, frames, segments)
    return root


def test_round_trip_keeps_numbers_and_segments_exact_and_frames_close(dataset_root: Path) -> None:
    ds = LeRobotDataset(dataset_root)
    assert ds.fps == 20 and len(ds.episodes) == len(EPISODES)
    for i, (task, frames, segments) in enumerate(EPISODES):
        meta = ds.episodes[i]
        assert (meta.index, meta.length, meta.task, meta.segments) == (i, len(frames), task, segments)
        got = ds.load_episode(i)
        np.testing.assert_array_equal(got.state, frames.state)
        np.testing.assert_array_equal(got.action, frames.action)
        for decoded, original in ((got.agent, frames.agent), (got.wrist, frames.wrist)):
            assert decoded.shape == original.shape and decoded.dtype == np.uint8
            err = np.abs(decoded.astype(int) - original.astype(int))
            assert err.mean() < 3.0, "within a small codec error"
            # frames are aligned: each decoded frame is closest to its own original, not to a neighbour
            for t in range(1, len(original) - 1):
                own = err[t].mean()
                assert own < np.abs(decoded[t].astype(int) - original[t + 1]).mean()
                assert own < np.abs(decoded[t].astype(int) - original[t - 1]).mean()


def test_sequential_views_match_the_per_episode_reader_in_file_order(dataset_root: Path) -> None:
    ds = LeRobotDataset(dataset_root)
    seen = []
    for pos, agent, wrist in ds.iter_views([2, 0, 2]):
        frames = ds.load_episode(pos)
        assert np.array_equal(agent, frames.agent) and np.array_equal(wrist, frames.wrist)
        seen.append(pos)
    assert seen == [0, 2], "each asked episode once, in file order"
    with pytest.raises(UserError, match="episode 7 out of range"):
        list(ds.iter_views([7]))


def test_metadata_files_follow_the_v3_layout(dataset_root: Path) -> None:
    info = json.loads((dataset_root / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 20
    assert info["total_episodes"] == 3 and info["total_frames"] == 52 and info["total_tasks"] == 2
    assert info["features"]["observation.state"] == {
        "dtype": "float32",
        "shape": [8],
        "names": ["joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6", "joint_7", "gripper"],
    }
    assert info["features"][AGENT_KEY]["dtype"] == "video" and info["features"][AGENT_KEY]["shape"] == [SIZE, SIZE, 3]
    for key in (AGENT_KEY, WRIST_KEY):
        assert (dataset_root / f"videos/{key}/chunk-000/file-000.mp4").stat().st_size > 0

    stats = json.loads((dataset_root / "meta" / "stats.json").read_text())
    states = np.concatenate([f.state for _, f, _ in EPISODES])
    np.testing.assert_allclose(stats["observation.state"]["mean"], states.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(stats["observation.state"]["std"], states.std(0), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(stats["action"]["max"], np.concatenate([f.action for _, f, _ in EPISODES]).max(0))
    assert np.shape(stats[AGENT_KEY]["mean"]) == (3, 1, 1) and stats["frame_index"]["max"] == [22.0]

    tasks = pq.read_table(dataset_root / "meta" / "tasks.parquet")
    assert tasks.to_pydict() == {
        "task_index": [0, 1],
        "task": ["put the red cube in the bowl", "press the button twice"],
    }
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]

    eps = pq.read_table(dataset_root / "meta/episodes/chunk-000/file-000.parquet").to_pydict()
    assert eps["dataset_from_index"] == [0, 23, 35] and eps["dataset_to_index"] == [23, 35, 52]
    assert eps[f"videos/{AGENT_KEY}/from_timestamp"] == [0.0, 23 / 20, 35 / 20]
    assert eps["subtask_outcomes"] == [["success", "drop"], ["success"], []]

    data = pq.read_table(dataset_root / "data/chunk-000/file-000.parquet").to_pydict()
    assert data["index"] == list(range(52)) and data["task_index"][23:36] == [1] * 12 + [0]
    assert data["frame_index"][23:26] == [0, 1, 2] and data["timestamp"][24] == pytest.approx(0.05)


def test_reader_treats_segments_without_outcomes_as_successes(dataset_root: Path, tmp_path: Path) -> None:
    copy = tmp_path / "users"
    shutil.copytree(dataset_root, copy)
    path = copy / "meta/episodes/chunk-000/file-000.parquet"
    table = pq.read_table(path)
    pq.write_table(table.drop_columns(["subtask_outcomes"]), path)
    ds = LeRobotDataset(copy)
    assert [s.outcome for s in ds.episodes[0].segments] == ["success", "success"]
    pq.write_table(
        table.drop_columns(["subtask_outcomes", "subtask_names", "subtask_start_frames", "subtask_end_frames"]), path
    )
    assert LeRobotDataset(copy).episodes[0].segments == ()


def test_reader_errors_name_what_is_wrong(dataset_root: Path, tmp_path: Path) -> None:
    with pytest.raises(UserError, match="not found"):
        LeRobotDataset(tmp_path / "nowhere")
    broken = tmp_path / "broken"
    shutil.copytree(dataset_root, broken)
    (broken / "meta" / "info.json").unlink()
    with pytest.raises(UserError, match=r"meta/info\.json is missing"):
        LeRobotDataset(broken)
    old = tmp_path / "old"
    shutil.copytree(dataset_root, old)
    info = json.loads((old / "meta" / "info.json").read_text())
    (old / "meta" / "info.json").write_text(json.dumps(info | {"codebase_version": "v2.1"}))
    with pytest.raises(UserError, match=r"v2\.1"):
        LeRobotDataset(old)
    (old / "meta" / "info.json").write_text(json.dumps(info))
    shutil.rmtree(old / "videos" / WRIST_KEY)
    with pytest.raises(UserError, match=r"video .*wrist.* is missing"):
        LeRobotDataset(old).load_episode(0)


def test_writer_refuses_a_non_empty_output_and_leaves_nothing_when_interrupted(tmp_path: Path) -> None:
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "x").write_text("keep me")
    with pytest.raises(UserError, match="not empty"):
        LeRobotWriter(taken, image_size=(SIZE, SIZE))
    target = tmp_path / "interrupted"
    frames = synthetic_episode(5, 3)
    with pytest.raises(KeyboardInterrupt), LeRobotWriter(target, image_size=(SIZE, SIZE)) as writer:
        writer.add_episode("task", frames, ())
        writer.begin_episode("task")
        writer.add_frame(frames.agent[0], frames.wrist[0], frames.state[0], frames.action[0])
        raise KeyboardInterrupt
    assert not target.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken"], "no temporary directory left behind"


def test_writer_checks_its_output_path_and_removes_the_parents_it_created(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("a file")
    with pytest.raises(UserError, match="is not a directory"):
        LeRobotWriter(tmp_path / "f" / "ds", image_size=(SIZE, SIZE))
    with pytest.raises(UserError, match="cannot create files in /proc"):
        LeRobotWriter("/proc/harnesswam-ds", image_size=(SIZE, SIZE))
    with pytest.raises(RuntimeError), LeRobotWriter(tmp_path / "new" / "deep" / "ds", image_size=(SIZE, SIZE)) as w:
        assert (tmp_path / "new" / "deep").is_dir()
        w.begin_episode("task")
        raise RuntimeError("interrupted")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f"], "parents it created are removed with the dataset"


def test_writer_rejects_bad_frames_and_segments(tmp_path: Path) -> None:
    frames = synthetic_episode(4, 4)
    with LeRobotWriter(tmp_path / "ds", image_size=(SIZE, SIZE)) as writer:
        writer.begin_episode("t")
        with pytest.raises(ValueError, match="uint8"):
            writer.add_frame(frames.agent[0].astype(np.float32), frames.wrist[0], frames.state[0], frames.action[0])
        with pytest.raises(ValueError, match=r"shape \(8,\)"):
            writer.add_frame(frames.agent[0], frames.wrist[0], frames.state[0][:7], frames.action[0])
        writer.add_frame(frames.agent[0], frames.wrist[0], frames.state[0], frames.action[0])
        with pytest.raises(ValueError, match="inside an episode of 1 frames"):
            writer.end_episode([Segment("press the button", 0, 1)])
        assert writer.end_episode([Segment("press the button", 0, 0)]).length == 1
    with pytest.raises(UserError, match="even"):
        LeRobotWriter(tmp_path / "odd", image_size=(33, 32))


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _write(root: Path, episodes: list[tuple[int, int]], force: bool = False) -> None:
    with LeRobotWriter(root, image_size=(SIZE, SIZE), force=force) as writer:
        for length, seed in episodes:
            writer.add_episode("task", synthetic_episode(length, seed), [Segment("press the button", 0, length - 1)])


def test_a_dataset_has_normal_permissions_and_is_replaced_only_with_force(tmp_path: Path) -> None:
    root = tmp_path / "ds"
    _write(root, [(4, 1)])
    assert root.stat().st_mode & 0o777 == 0o777 & ~_umask(), "not mkdtemp's 0700"
    for path in root.rglob("*"):
        want = (0o777 if path.is_dir() else 0o666) & ~_umask()
        assert path.stat().st_mode & 0o777 == want, path
    with pytest.raises(UserError, match="already exists and is not empty; pass --force"):
        _write(root, [(6, 2)])
    assert [e.length for e in LeRobotDataset(root).episodes] == [4]
    _write(root, [(6, 2), (5, 3)], force=True)
    assert [e.length for e in LeRobotDataset(root).episodes] == [6, 5]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"], "the replaced dataset is gone, no temporary left"
    other = tmp_path / "notes"
    other.mkdir()
    (other / "keep.txt").write_text("x")
    with pytest.raises(UserError, match="not a LeRobot dataset; --force replaces only a dataset"):
        _write(other, [(4, 1)], force=True)
    (tmp_path / "file").write_text("x")
    with pytest.raises(UserError, match="is a file"):
        _write(tmp_path / "file", [(4, 1)])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds", "file", "notes"]


def _broken_copy(dataset_root: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "copy"
    shutil.copytree(dataset_root, copy)
    return copy


def test_a_missing_or_truncated_data_file_is_named_when_the_dataset_opens(dataset_root: Path, tmp_path: Path) -> None:
    copy = _broken_copy(dataset_root, tmp_path)
    data = copy / "data" / "chunk-000" / "file-000.parquet"
    data.write_bytes(data.read_bytes()[: data.stat().st_size // 2])
    with pytest.raises(UserError, match=r"file-000\.parquet: not a readable parquet file"):
        LeRobotDataset(copy)
    data.unlink()
    with pytest.raises(UserError, match=r"data file data/chunk-000/file-000\.parquet is missing"):
        LeRobotDataset(copy)


def test_a_data_file_with_fewer_rows_than_the_episodes_table_is_named(dataset_root: Path, tmp_path: Path) -> None:
    copy = _broken_copy(dataset_root, tmp_path)
    data = copy / "data" / "chunk-000" / "file-000.parquet"
    table = pq.read_table(data)
    pq.write_table(table.slice(0, table.num_rows - 1), data)
    with pytest.raises(UserError, match=rf"holds {table.num_rows - 1} frame rows, the episodes table lists"):
        LeRobotDataset(copy)


@pytest.mark.parametrize("keep", [0.5, 0.02])
def test_a_truncated_video_is_one_error_naming_it(dataset_root: Path, tmp_path: Path, keep: float) -> None:
    copy = _broken_copy(dataset_root, tmp_path)
    video = next((copy / "videos" / WRIST_KEY).rglob("*.mp4"))
    video.write_bytes(video.read_bytes()[: int(video.stat().st_size * keep)])
    with pytest.raises(UserError, match=r"file-000\.mp4: not a readable video \(truncated") as info:
        LeRobotDataset(copy)
    assert "\n" not in str(info.value) and "ffmpeg version" not in str(info.value)
    with pytest.raises(UserError, match=r"not a readable video") as info:
        read_video(video, 0, 3)
    assert "\n" not in str(info.value) and "ffmpeg version" not in str(info.value)


def test_segments_are_written_in_lerobots_convention_and_read_in_both(dataset_root: Path, tmp_path: Path) -> None:
    path = dataset_root / "meta/episodes/chunk-000/file-000.parquet"
    eps = pq.read_table(path).to_pydict()
    assert eps["subtask_start_frames"][:2] == [[0, 11], [0]]
    assert eps["subtask_end_frames"][:2] == [[11, 23], [12]], "each end is the next start (or the length)"
    assert eps["subtask_start_times"][0] == [0.0, 11 / 20] and eps["subtask_end_times"][0] == [11 / 20, 23 / 20]
    want = [ep.segments for ep in LeRobotDataset(dataset_root).episodes]
    assert want[0] == EPISODES[0][2] and LeRobotDataset(dataset_root).subtask_ends == "exclusive"

    # an older HarnessWAM dataset: inclusive ends, no times columns
    copy = tmp_path / "inclusive"
    shutil.copytree(dataset_root, copy)
    table = pq.read_table(path).drop_columns(["subtask_start_times", "subtask_end_times"])
    inclusive = [[e - 1 for e in ends] for ends in table.column("subtask_end_frames").to_pylist()]
    table = table.set_column(table.schema.get_field_index("subtask_end_frames"), "subtask_end_frames", [inclusive])
    pq.write_table(table, copy / "meta/episodes/chunk-000/file-000.parquet")
    ds = LeRobotDataset(copy)
    assert ds.subtask_ends == "inclusive" and [ep.segments for ep in ds.episodes] == want

    # LeRobot's own ends without times columns are still recognised (an end equal to the next start)
    pq.write_table(
        pq.read_table(path).drop_columns(["subtask_start_times", "subtask_end_times"]),
        copy / "meta/episodes/chunk-000/file-000.parquet",
    )
    ds = LeRobotDataset(copy)
    assert ds.subtask_ends == "exclusive" and [ep.segments for ep in ds.episodes] == want

    # a segment that ends where it starts (empty under the exclusive reading) is named
    bad = pq.read_table(path)
    ends = bad.column("subtask_end_frames").to_pylist()
    ends[0] = [0, 23]
    bad = bad.set_column(bad.schema.get_field_index("subtask_end_frames"), "subtask_end_frames", [ends])
    pq.write_table(bad, copy / "meta/episodes/chunk-000/file-000.parquet")
    with pytest.raises(UserError, match="subtask 'pick up the red cube' ends"):
        LeRobotDataset(copy)
