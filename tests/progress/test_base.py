"""The progress-model protocol: pure, and the shipped estimator satisfies it."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from harnesswam.progress.base import ProgressEstimate, ProgressModel
from harnesswam.progress.estimator import ProgressEstimator
from harnesswam.types import Observation


def test_the_shipped_estimator_is_a_progress_model():
    est = ProgressEstimator.load()
    assert isinstance(est, ProgressModel)
    est.reset("open the top drawer")
    frame = np.zeros((256, 256, 3), np.uint8)
    out = est.push(Observation(frame, frame, np.zeros(7), 1.0, 0))
    assert isinstance(out, ProgressEstimate) and out.step == 1 and 0.0 <= out.progress <= 1.0


def test_an_object_without_push_is_not_a_progress_model():
    class ResetOnly:
        def reset(self, prompt: str) -> None: ...

    assert not isinstance(ResetOnly(), ProgressModel)


def test_the_protocol_and_the_event_detector_import_no_torch_or_numpy():
    code = (
        "import json, sys; import harnesswam.progress.base, harnesswam.progress.events; "
        "print(json.dumps(sorted(m for m in ('torch', 'numpy') if m in sys.modules)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60)
    assert json.loads(out.stdout) == []
