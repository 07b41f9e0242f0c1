"""Any WAM of ours as a vla-eval model server (`WAMModelServer`, built on vla-eval's `PredictModelServer`), and
the scripted executor served that way with a mirror world (`scripted_model_server`, `harnesswam serve-wam
--protocol vla-eval`).

vla-eval's own server code does the wire (hello with our specs, episode_start / observation / episode_end, error
replies that keep the connection open, ``GET /health`` and ``/config``). Per connection, the WAM is reset with the
observation's ``task_description`` on the first observation after each ``episode_start`` and whenever that prompt
changes; episodes started and ended with no observation between them (a recovery's extra reset, from `VlaEvalWAM`)
are replayed there as resets first, with their task's ``prompt``, as the WAM in process would have seen them. With
`chunk_size` set (the default: the WAM's ``action_horizon``), each observation gets one action ``(D,)`` from the
buffered chunk, as every vla-eval benchmark expects; with ``chunk_size=None``, or for an episode whose
``episode_start`` task asks ``"harnesswam/chunks": "whole"`` (our `VlaEvalWAM` from `harnesswam run`), the whole
chunk ``(H, D)``. One WAM serves every connection, one `predict` at a time (vla-eval's lock): its state is not per
client.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import numpy as np

from harnesswam._optional import require
from harnesswam.errors import UserError, WAMProtocolError
from harnesswam.wam.base import WAM
from harnesswam.wam.vla_eval import CHUNKS_KEY, EPISODE_KEY, VlaEvalMapping

_predict = require("vla_eval.model_servers.predict", "vla-eval")
_specs = require("vla_eval.specs", "vla-eval")

JOINT_SPEC = "absolute_joint_positions"  # our action format: 7 joint targets (rad), then the gripper opening
STATE_SPEC = "joint_positions7_gripper1"  # our state format: [q (7 joints), u]
MAX_EPISODES = 32  # announced mirror episodes a served scripted executor keeps (as `serve-wam`'s openpi server)


class WAMModelServer(_predict.PredictModelServer):
    """`wam` as a vla-eval model server; `before_infer(observation)` runs under vla-eval's predict lock before each
    reset and infer (the served scripted WAM syncs its mirror there); `observation_params` go out in hello and
    vla-eval's orchestrator passes them to the benchmark's constructor (our served scripted executor asks our
    benchmark for ``send_sim_state``)."""

    def __init__(
        self,
        wam: WAM,
        mapping: VlaEvalMapping | None = None,
        chunk_size: int | str | None = "horizon",
        before_infer: Callable[[dict[str, Any]], None] | None = None,
        observation_params: dict[str, Any] | None = None,
        action_low: Any = None,
        action_high: Any = None,
    ) -> None:
        horizon = wam.metadata.get("action_horizon")
        if chunk_size == "horizon":
            chunk_size = int(horizon) if horizon else None
        if chunk_size is not None and (type(chunk_size) is not int or chunk_size <= 0):
            raise UserError(f"chunk_size must be a positive int, None or 'horizon', got {chunk_size!r}")
        super().__init__(chunk_size=chunk_size)
        self.wam, self.mapping = wam, mapping or VlaEvalMapping()
        self._before, self._params = before_infer, dict(observation_params or {})
        self._low, self._high = action_low, action_high
        self._prompts: dict[str, str | None] = {}  # per session: the prompt the WAM was last reset with
        self._starts: dict[str, list[str | None]] = {}  # per session: prompts of episodes started since an observation
        self._lock = threading.Lock()  # the WAM's state is shared by every session

    def restart(self) -> None:
        """Reset the WAM at every session's next observation (its state was replaced)."""
        self._prompts.clear()

    async def on_episode_start(self, config: dict[str, Any], ctx: Any) -> None:
        task = config.get("task") if isinstance(config, dict) else None
        task = task if isinstance(task, dict) else {}
        if task.get(CHUNKS_KEY) == "whole":
            self._session_chunk_sizes[ctx.session_id] = None  # vla-eval's per-session chunk size: no buffering
        await super().on_episode_start(config, ctx)
        self._prompts[ctx.session_id] = None  # reset at the next observation
        prompt = task.get("prompt")
        self._starts.setdefault(ctx.session_id, []).append(prompt if isinstance(prompt, str) else None)

    async def on_episode_end(self, result: dict[str, Any], ctx: Any) -> None:
        await super().on_episode_end(result, ctx)
        self._prompts.pop(ctx.session_id, None)

    def predict(self, obs: dict[str, Any], ctx: Any) -> dict[str, Any]:
        key = self.mapping.prompt_key
        prompt = obs.get(key) if key else None
        if not isinstance(prompt, str):
            raise WAMProtocolError(f"observation: {key!r} must be the prompt string, got {type(prompt).__name__}")
        with self._lock:
            if self._before is not None:
                self._before(obs)
            for earlier in self._starts.pop(ctx.session_id, [])[:-1]:  # episodes that saw no observation
                self.wam.reset(earlier if earlier is not None else prompt)
            if self._prompts.get(ctx.session_id) != prompt:
                self.wam.reset(prompt)
                self._prompts[ctx.session_id] = prompt
            chunk = self.wam.infer(self.mapping.observation(obs, ctx.step))
        return {"actions": np.asarray(chunk.actions, dtype=np.float64)}

    def _normalize_result(self, result: dict[str, Any], ctx: Any) -> dict[str, Any]:
        """vla-eval's trim to `chunk_size`, without its cast to float32: our joint targets stay float64, so a served
        WAM gives the same actions as in process (vla-eval decodes any float dtype)."""
        if result.get("actions") is None:
            return result
        actions = np.asarray(result["actions"], dtype=np.float64)
        size = self._get_chunk_size(ctx)
        return {**result, "actions": actions[:size] if size is not None and actions.ndim == 2 else actions}

    def get_observation_params(self) -> dict[str, Any]:
        return dict(self._params)

    def get_action_spec(self) -> dict[str, Any]:
        dims = self.mapping.action_dim
        joint_range = None
        if self._low is not None and self._high is not None:
            joint_range = (float(np.min(self._low[: dims - 1])), float(np.max(self._high[: dims - 1])))
        return {
            "joints": _specs.DimSpec("joints", dims - 1, JOINT_SPEC, joint_range),
            "gripper": _specs.DimSpec("gripper", 1, "continuous_01", (0.0, 1.0)),
        }

    def get_observation_spec(self) -> dict[str, Any]:
        spec: dict[str, Any] = {}
        for camera in (self.mapping.agent_camera, self.mapping.wrist_camera):
            if camera is not None:
                spec[camera] = _specs.IMAGE_RGB
        if self.mapping.state_key is not None:
            spec["state"] = _specs.DimSpec("state", self.mapping.action_dim, STATE_SPEC)
        spec["language"] = _specs.LANGUAGE
        return spec


def scripted_model_server(
    task: str, seed: int, failures: bool = True, failure_scale: float = 1.0, mapping: VlaEvalMapping | None = None
) -> WAMModelServer:
    """The scripted executor (oracle) as a vla-eval model server over a mirror episode of `task` reset with `seed`.

    Each observation's ``"harnesswam/sim_state"`` overwrites the mirror before the executor reads it. When an
    observation also names its episode (``"harnesswam/episode"``: ``{task, seed, run}``, which our tabletop benchmark
    sends with the state, with its own episode counter, and `VlaEvalWAM` given an episode with its client id), the
    mirror and executor of that episode serve it, built at its first observation, as in process each episode has its
    own executor; one server then serves a whole evaluation, several episodes at once (`harnesswam eval --workers N`)
    included. The last `MAX_EPISODES` announced are kept (the least recently used is dropped). Without it the server
    serves the one episode it was started for, every skill of it (vla-eval episodes are skills when `VlaEvalWAM` is
    the client)."""
    from harnesswam.envs.tabletop.core import JOINT_HI, JOINT_LO, TabletopSim
    from harnesswam.envs.tabletop.env import TabletopPrivileged
    from harnesswam.envs.tabletop.executor import FailureConfig, ScriptedExecutor
    from harnesswam.wam.websocket import SIM_STATE_KEY

    try:
        config = FailureConfig.scaled(failure_scale) if failures else FailureConfig.off()
    except ValueError as exc:
        raise UserError(str(exc)) from None

    class Mirrored:
        """The executor of the current mirror episode, one per announced episode (the current one is chosen by
        each observation's announcement)."""

        def __init__(self) -> None:
            self.episode: dict[str, Any] = {}
            self._held: OrderedDict[str, tuple[dict[str, Any], Any, Any]] = OrderedDict()  # key -> episode, sim, exe
            self.load({"task": task, "seed": seed})

        def load(self, episode: dict[str, Any]) -> None:
            """Make `episode` the current one, building its mirror and executor at its first observation."""
            key = repr(sorted(episode.items()))
            if key not in self._held:
                sim = TabletopSim(episode["task"], render=False)  # the mirror: nothing steps it, requests overwrite it
                sim.reset(episode["seed"])
                executor = ScriptedExecutor(TabletopPrivileged(sim), failures=config, seed=episode["seed"])
                self._held[key] = (dict(episode), sim, executor)
                while len(self._held) > MAX_EPISODES:
                    self._held.popitem(last=False)
            self._held.move_to_end(key)
            self.episode, self.sim, self.executor = self._held[key]

        @property
        def metadata(self) -> dict[str, Any]:
            return self.executor.metadata

        def reset(self, prompt: str) -> None:
            self.executor.reset(prompt)

        def infer(self, obs: Any) -> Any:
            return self.executor.infer(obs)

    wam = Mirrored()

    def sync(observation: dict[str, Any]) -> None:
        episode = observation.get(EPISODE_KEY)
        if episode is not None:
            if not (
                isinstance(episode, dict) and isinstance(episode.get("task"), str) and type(episode.get("seed")) is int
            ):
                raise UserError(f"{EPISODE_KEY!r} must be a map {{task: str, seed: int, ...}}, got {episode!r:.80}")
            if wam.episode != episode:
                wam.load(episode)  # its first observation follows an episode_start: the executor is reset there
        state = observation.get(SIM_STATE_KEY)
        if not isinstance(state, dict):
            raise UserError(
                f"the served scripted executor needs the client's simulator state under {SIM_STATE_KEY!r} in every "
                "observation: TabletopBenchmark(send_sim_state=True), or VlaEvalWAM(..., sim_state=...)"
            )
        wam.sim.set_world_state(state)

    low, high = [*JOINT_LO, 0.0], [*JOINT_HI, 1.0]
    server = WAMModelServer(wam, mapping=mapping, before_infer=sync, observation_params={"send_sim_state": True},
                            action_low=low, action_high=high)  # fmt: skip
    return server


def serve_forever(server: WAMModelServer, host: str, port: int, label: str) -> None:
    """Serve `server` with vla-eval's server on host:port (0: a free port) until interrupted; prints
    ``serving <label> at <url>`` once it listens."""
    api = require("vla_eval.api", "vla-eval")
    handle = api.serve_background(server, host=host, port=port)
    try:
        print(f"serving {label} at {handle.url}", flush=True)
        threading.Event().wait()
    finally:
        handle.close()
