"""Episode videos: the one mp4 writer of the command line (`mp4_writer`, used by `record` and `run`) and
`VideoMonitor`, a trace monitor that writes both views side by side with the active node, the step and the
progress and completion bars drawn in a band under them."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from harnesswam.progress.base import ProgressEstimate
    from harnesswam.types import Observation

FPS = 20  # the control rate of the tabletop suite: one frame per control step


def mp4_writer(path: str | Path, fps: int = FPS) -> Any:
    """An imageio writer of an H.264 mp4 at `path` (yuv420p, so frame sides must be even); append uint8 HxWx3
    frames with ``append_data``, close it (or use it as a context manager) to finish the file."""
    import imageio.v2 as imageio

    return imageio.get_writer(
        path,
        format="FFMPEG",
        mode="I",
        fps=fps,
        codec="libx264",
        pixelformat="yuv420p",
        quality=None,
        macro_block_size=1,
        ffmpeg_log_level="error",
        output_params=["-crf", "20", "-preset", "veryfast"],
    )


class VideoMonitor:
    """Writes each frame the loop steps through to an mp4 (a `runtime.trace.Monitor`; records are ignored).

    Each frame is the agent view and the wrist view side by side, over a band showing the step, the active node
    and its attempt, and bars for the progress estimate (blue) and the completion probability (orange); a frame
    without an estimate (before a node starts, after a recovery, WAM + Whole Task) shows empty bars."""

    def __init__(self, path: str | Path, fps: int = FPS) -> None:
        self.path = Path(path)
        self.fps = fps
        self.frames = 0
        self._writer: Any = None
        self._font: Any = None
        self._attempt: dict[str, int] = {}

    def record(self, record: dict[str, Any]) -> None:
        if record.get("kind") == "node_start":
            self._attempt[str(record.get("node"))] = int(record.get("attempt") or 1)

    def frame(self, obs: Observation, estimate: ProgressEstimate | None, node: str | None) -> None:
        import numpy as np

        views = np.hstack([obs.agent_rgb, obs.wrist_rgb])
        if self._writer is None:
            self._writer = mp4_writer(self.path, self.fps)
        self._writer.append_data(self._compose(views, obs.step, estimate, node))
        self.frames += 1

    def close(self) -> None:
        """Finish the file (idempotent)."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def _compose(self, views: Any, step: int, estimate: ProgressEstimate | None, node: str | None) -> Any:
        import numpy as np
        from PIL import Image, ImageDraw, ImageFont

        h, w = views.shape[:2]
        band = max(24, (h // 6) // 2 * 2)  # even, so the frame stays H.264-friendly
        if self._font is None:
            self._font = ImageFont.load_default(size=max(9, band // 3))
        canvas = Image.new("RGB", (w, h + band), (22, 26, 34))
        canvas.paste(Image.fromarray(views), (0, 0))
        draw = ImageDraw.Draw(canvas)
        attempt = self._attempt.get(node or "", 1)
        label = f"step {step}  " + (f"{node}" + (f" (attempt {attempt})" if attempt > 1 else "") if node else "-")
        pad = max(2, band // 12)
        draw.text((pad, h + pad), label, fill=(235, 238, 245), font=self._font)
        if estimate is not None:
            values = f"p {estimate.progress:.2f}  c {estimate.completion:.2f}"
            draw.text((w - pad, h + pad), values, fill=(235, 238, 245), font=self._font, anchor="ra")
        bar_h = max(3, band // 7)
        x0, x1 = pad, w - pad
        for i, (value, colour) in enumerate(
            (
                (None if estimate is None else estimate.progress, (66, 165, 245)),
                (None if estimate is None else estimate.completion, (255, 152, 0)),
            )
        ):
            y0 = h + band - pad - (2 - i) * (bar_h + pad) + pad
            draw.rectangle((x0, y0, x1, y0 + bar_h - 1), fill=(60, 66, 80))
            if value is not None:
                frac = min(1.0, max(0.0, float(value)))
                draw.rectangle((x0, y0, x0 + round((x1 - x0) * frac), y0 + bar_h - 1), fill=colour)
        return np.asarray(canvas)
