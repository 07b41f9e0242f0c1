"""How our Observation and ActionChunk map onto a WAM server's keys (`KeyMapping`), with its presets, the image
resizing and the reply validation every remote action goes through before it can reach an env."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from harnesswam.errors import UserError, WAMProtocolError
from harnesswam.types import ActionChunk, Observation

LAYOUTS = ("horizon_dim", "channels_frames_steps")  # (H, D) as openpi; (C, F, S) as LingBot-VA
RESIZES = ("area", "nearest")


@dataclass(frozen=True)
class KeyMapping:
    """Observation -> request keys and reply -> ActionChunk for one server (presets: `openpi_libero`,
    `lingbot_libero`, `harnesswam`). The state sent is ``[q (7 joints), u (gripper opening)]``, float64."""

    image_key: str | None = "observation/image"  # agent view (HxWx3 uint8); None: not sent
    wrist_image_key: str | None = "observation/wrist_image"  # wrist view; None: not sent
    state_key: str | None = "observation/state"  # [q, u]; None: not sent (LingBot-VA takes no proprio)
    prompt_key: str | None = "prompt"  # the skill prompt, in every request; None: not sent
    obs_key: str | None = None  # when set, images and state go in a nested map under this key (LingBot-VA: "obs")
    image_size: int | None = 224  # square side the views are resized to; None: sent as rendered
    resize: str = "area"  # "area" (box average over the source pixels) or "nearest"
    action_key: str = "actions"  # reply key of the action array
    layout: str = "horizon_dim"  # one of LAYOUTS; (C, F, S) flattens to (F*S, C) in frame-major order
    channels: tuple[int, ...] | None = None  # reply channels used, in order (None: all)
    action_dim: int = 8  # channels an action must have after selection: 7 joint targets + gripper for tabletop
    action_low: tuple[float, ...] | None = None  # per-channel lower limit (None: the server metadata's, if any)
    action_high: tuple[float, ...] | None = None  # per-channel upper limit (None: the server metadata's, if any)
    reset_key: str | None = None  # when set, the first request after reset(prompt) carries {reset_key: True}
    skip_first_frame: bool = False  # LingBot-VA: the first chunk after a reset drops frame 0 (the current frame)

    def __post_init__(self) -> None:
        if self.layout not in LAYOUTS:
            raise UserError(f"KeyMapping.layout must be one of {LAYOUTS}, got {self.layout!r}")
        if self.resize not in RESIZES:
            raise UserError(f"KeyMapping.resize must be one of {RESIZES}, got {self.resize!r}")
        if self.image_size is not None and not (type(self.image_size) is int and 0 < self.image_size <= 4096):
            raise UserError(f"KeyMapping.image_size must be an int in 1..4096 or None, got {self.image_size!r}")
        if type(self.action_dim) is not int or self.action_dim <= 0:
            raise UserError(f"KeyMapping.action_dim must be a positive int, got {self.action_dim!r}")
        if self.channels is not None and len(self.channels) != self.action_dim:
            raise UserError(
                f"KeyMapping.channels selects {len(self.channels)} channels, action_dim is {self.action_dim}"
            )
        for name in ("action_low", "action_high"):
            value = getattr(self, name)
            if value is not None and len(value) != self.action_dim:
                raise UserError(f"KeyMapping.{name} needs {self.action_dim} values, got {len(value)}")

    @classmethod
    def openpi_libero(cls, **overrides: Any) -> KeyMapping:
        """openpi's LIBERO example keys (pi0 / pi0.5 LIBERO checkpoints), 224² views, reply ``actions (H, D)``."""
        return cls(**overrides)

    @classmethod
    def lingbot_libero(cls, **overrides: Any) -> KeyMapping:
        """LingBot-VA's LIBERO keys under ``obs``, 128² views, no state, reply ``action (C, F, S)``."""
        base = dict(image_key="observation.images.agentview_rgb", wrist_image_key="observation.images.eye_in_hand_rgb",
                    state_key=None, obs_key="obs", image_size=128, action_key="action",
                    layout="channels_frames_steps", skip_first_frame=True)  # fmt: skip
        return cls(**(base | overrides))

    @classmethod
    def harnesswam(cls, **overrides: Any) -> KeyMapping:
        """The keys `harnesswam serve-wam` reads: openpi's, views as rendered, with the explicit reset flag."""
        return cls(**({"image_size": None, "reset_key": "reset"} | overrides))

    # ----- observation -> request --------------------------------------------------------------------------------
    def request(self, obs: Observation, prompt: str | None) -> dict[str, Any]:
        """The request map for `obs` (views resized, state ``[q, u]``); the prompt at top level."""
        body: dict[str, Any] = {}
        agent, wrist = obs.views() if (self.image_key or self.wrist_image_key) else (None, None)
        for key, image in ((self.image_key, agent), (self.wrist_image_key, wrist)):
            if key is not None:
                body[key] = resize(image, self.image_size, self.resize) if self.image_size else image
        if self.state_key is not None:
            body[self.state_key] = state_vector(obs)
        out: dict[str, Any] = {self.obs_key: body} if self.obs_key else body
        if self.prompt_key is not None and prompt is not None:
            out[self.prompt_key] = prompt
        return out

    def observation(self, request: Mapping[str, Any], step: int) -> Observation:
        """The Observation a server reads back from a request built by `request` (views kept as sent)."""
        body = request.get(self.obs_key) if self.obs_key else request
        if not isinstance(body, Mapping):
            raise WAMProtocolError(f"request: {self.obs_key!r} must be a map, got {type(body).__name__}")
        views = []
        for key in (self.image_key, self.wrist_image_key):
            image = body.get(key) if key else None
            if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
                raise WAMProtocolError(f"request: {key!r} must be an HxWx3 uint8 image, got {_describe(image)}")
            views.append(image)
        state = body.get(self.state_key) if self.state_key else None
        if not isinstance(state, np.ndarray) or state.ndim != 1 or state.shape[0] < 2 or state.dtype.kind != "f":
            raise WAMProtocolError(f"request: {self.state_key!r} must be a float vector [q, u], got {_describe(state)}")
        return Observation(agent_rgb=views[0], wrist_rgb=views[1], q=np.array(state[:-1], dtype=np.float64),
                           u=float(state[-1]), step=step)  # fmt: skip

    # ----- reply -> actions ----------------------------------------------------------------------------------------
    def raw_actions(self, reply: Any) -> np.ndarray:
        """The reply's action array as sent (checked to be a numeric array of the layout's rank)."""
        if not isinstance(reply, Mapping):
            raise WAMProtocolError(f"reply: expected a map with {self.action_key!r}, got {_describe(reply)}")
        if self.action_key not in reply:
            raise WAMProtocolError(f"reply: no {self.action_key!r} key (keys: {sorted(map(str, reply))})")
        raw = reply[self.action_key]
        rank = 2 if self.layout == "horizon_dim" else 3
        if not isinstance(raw, np.ndarray) or raw.ndim != rank or raw.dtype.kind not in "fiu":
            raise WAMProtocolError(f"reply: {self.action_key!r} must be a numeric {rank}-D array, got {_describe(raw)}")
        return raw

    def chunk(self, raw: np.ndarray, info: dict[str, Any], metadata: Mapping[str, Any], skip: int = 0) -> ActionChunk:
        """The validated ActionChunk of a raw reply array; `skip` drops that many leading frames (C, F, S only)."""
        if self.layout == "channels_frames_steps":
            raw = raw[:, skip:, :]
            actions = np.transpose(raw, (1, 2, 0)).reshape(-1, raw.shape[0])  # action[:, f, s] is step f*S + s
        else:
            actions = raw
        if self.channels is not None:
            if max(self.channels) >= actions.shape[1]:
                raise WAMProtocolError(f"reply: channels {self.channels} asked of actions with {actions.shape[1]}")
            actions = actions[:, list(self.channels)]
        actions = np.array(actions, dtype=np.float64)
        low = self.action_low if self.action_low is not None else metadata.get("action_low")
        high = self.action_high if self.action_high is not None else metadata.get("action_high")
        validate_actions(actions, self.action_dim, low, high)
        return ActionChunk(actions=actions, info=info)


def validate_actions(actions: np.ndarray, action_dim: int, low: Any = None, high: Any = None) -> None:
    """WAMProtocolError unless `actions` is a finite (H>0, action_dim) array within [low, high] per channel."""
    if actions.ndim != 2 or actions.shape[0] == 0 or actions.shape[1] != action_dim:
        raise WAMProtocolError(f"reply: actions must have shape (H>0, {action_dim}), got {actions.shape}")
    bad = ~np.isfinite(actions)
    if bad.any():
        row, col = (int(i) for i in np.argwhere(bad)[0])
        raise WAMProtocolError(f"reply: action {row} channel {col} is {actions[row, col]} (not finite)")
    for bound, side in ((low, "low"), (high, "high")):
        if bound is None:
            continue
        limit = np.asarray(bound, dtype=np.float64)
        if limit.shape != (action_dim,):
            raise WAMProtocolError(f"the action_{side} limits need {action_dim} values, got shape {limit.shape}")
        out = actions < limit - 1e-9 if side == "low" else actions > limit + 1e-9
        if out.any():
            row, col = (int(i) for i in np.argwhere(out)[0])
            raise WAMProtocolError(
                f"reply: action {row} channel {col} = {actions[row, col]:.6g} is outside the limit "
                f"[{_at(low, col, '-inf')}, {_at(high, col, 'inf')}]"
            )


def state_vector(obs: Observation) -> np.ndarray:
    """``[q..., u]`` as float64."""
    return np.concatenate([np.asarray(obs.q, dtype=np.float64), [float(obs.u)]])


def resize(image: np.ndarray, size: int, method: str = "area") -> np.ndarray:
    """`image` (HxWx3 uint8) resized to size x size: "area" averages the source pixels each target pixel covers
    (exact box weights, for any ratio), "nearest" takes the source pixel under each target pixel's centre."""
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.dtype != np.uint8:
        raise UserError(f"resize: expected an HxWxC uint8 image, got {_describe(image)}")
    h, w = image.shape[:2]
    if (h, w) == (size, size):
        return image
    if method == "nearest":
        rows = ((np.arange(size) + 0.5) * h / size).astype(np.int64)
        cols = ((np.arange(size) + 0.5) * w / size).astype(np.int64)
        return image[rows][:, cols]
    out = _area_axis(_area_axis(image.astype(np.float32), h, size, axis=0), w, size, axis=1)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def _area_axis(x: np.ndarray, n_in: int, n_out: int, axis: int) -> np.ndarray:
    """`x` box-resampled along `axis`: target i averages source interval [i, i+1) * n_in / n_out, each source
    pixel weighted by its overlap. A target covers at most ceil(n_in / n_out) + 1 pixels: one tap per slot."""
    edges = np.arange(n_out + 1) * (n_in / n_out)
    first = np.floor(edges[:-1]).astype(np.int64)
    taps = int(np.ceil(n_in / n_out)) + 1
    out = np.zeros((*x.shape[:axis], n_out, *x.shape[axis + 1 :]), dtype=np.float32)
    shape = [1] * x.ndim
    shape[axis] = n_out
    for t in range(taps):
        src = first + t
        overlap = np.clip(np.minimum(edges[1:], src + 1) - np.maximum(edges[:-1], src), 0.0, None)
        weight = (overlap * (n_out / n_in)).astype(np.float32).reshape(shape)
        out += weight * np.take(x, np.minimum(src, n_in - 1), axis=axis)
    return out


def _at(bound: Any, i: int, unbounded: str) -> str:
    return unbounded if bound is None else f"{float(bound[i]):.6g}"


def _describe(value: Any) -> str:
    if isinstance(value, np.ndarray):
        return f"array {value.shape} {value.dtype}"
    return f"{type(value).__name__} {value!r:.60}"
