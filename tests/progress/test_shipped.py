"""The shipped tabletop checkpoint loads, covers the suite's prompts and carries its validation record."""

import numpy as np

from harnesswam.progress.checkpoint import SHIPPED
from harnesswam.progress.estimator import ProgressEstimator


def test_shipped_checkpoint_loads_and_estimates():
    assert SHIPPED.is_file() and SHIPPED.stat().st_size <= 20_000_000
    est = ProgressEstimator.load()
    assert est.config.window == 5 and est.config.n_views == 2
    assert {"press the button", "open the top drawer", "pick up the red cube"} <= set(est.config.vocab)
    assert est.record["metrics"]["val"]["mae"] <= 0.08
    assert len(est.record["split"]["test"]) > 0
    frames = np.random.default_rng(0).integers(0, 255, size=(5, 2, 256, 256, 3), dtype=np.uint8)
    p, c, bins = est.estimate(frames, "open the top drawer")
    assert 0.0 <= float(p) <= 1.0 and 0.0 <= float(c) <= 1.0 and bins.shape == (10,)


def test_shipped_checkpoint_identifies_its_training_data_without_a_local_path():
    dataset = ProgressEstimator.load().record["dataset"]
    assert set(dataset) == {"name", "fingerprint", "segments", "episodes", "seeds", "render_version"}
    assert dataset["episodes"] == 100 and dataset["seeds"] == list(range(2000, 2100))  # docs/progress.md Reproduce
    assert isinstance(dataset["render_version"], int) and dataset["render_version"] >= 1
    assert "/" not in dataset["name"]


def test_streaming_runs_on_its_own_thread_count_and_restores_the_processs() -> None:
    import pytest
    import torch

    from harnesswam.errors import UserError
    from harnesswam.types import Observation

    before = torch.get_num_threads()
    seen: list[int] = []
    est = ProgressEstimator.load(threads=1)
    encode = est.model.encode_frames

    def watched(x):  # the real encoder, noting the thread count it runs on
        seen.append(torch.get_num_threads())
        return encode(x)

    est.model.encode_frames = watched
    frame = np.zeros((64, 64, 3), np.uint8)
    est.reset("pick up the red cube")
    est.push(Observation(frame, frame, np.zeros(7), 1.0, 1))
    assert seen == [1] and torch.get_num_threads() == before
    with pytest.raises(UserError, match="threads must be a positive integer"):
        ProgressEstimator.load(threads=0)
