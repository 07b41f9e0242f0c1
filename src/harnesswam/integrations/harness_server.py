"""HarnessWAM itself as a vla-eval model server (`HarnessModelServer`, `harnesswam serve --protocol vla-eval`): the
whole harness (Task Manager, progress model, inner WAM, recovery) behind vla-eval's model-server interface, so a
vla-eval benchmark evaluates a HarnessWAM-wrapped policy with no code of ours inside the benchmark.

A vla-eval server is called once per observation; our loop steps its env itself. Control is inverted with one
harness episode per vla-eval episode, on a worker thread, against a `ForwardingEnv`: its `step(action)` hands the
action to the server side and blocks until the benchmark's next observation arrives; `observe`, `view` and
`embodiment_state` read the last observation; `drive_to` (recovery) is a series of `step` calls, so recovery goes out
as ordinary actions. The episode's instruction is the first observation's ``task_description`` (or the task's
``prompt`` / ``task_description`` / ``instruction``); its step budget is `ServerOptions.step_budget`, else the task's
``max_steps``, else the tabletop task's own budget when the task names one, else `DEFAULT_STEP_BUDGET` (vla-eval
does not send its ``max_steps`` to the server: the benchmark may end the episode first).

The inner WAM is the scripted executor over a mirror `TabletopSim` (an ORACLE: it reads the simulator state our
`TabletopBenchmark` sends under ``"harnesswam/sim_state"`` with ``send_sim_state``, which this server asks for in its
hello), or a WAM server (`ServerOptions.wam`, a `RemoteWAM`; with the ``harnesswam`` keys it is the served oracle and
gets the forwarded simulator state too). The Task Manager's reasoner is the embedded one over RGB perception, or a
VLM behind an OpenAI-compatible server (`ServerOptions.reasoner` / ``vlm``, built by `eval.episodes.task_manager`
as for `harnesswam run`). It sees only RGB, proprio and the instruction: the simulator state goes to the inner WAM
alone.

Each observation is answered with the harness's next action (within `act_timeout` seconds); once the harness has
finished, with a hold action (the current joints; vla-eval has no done flag). At ``episode_end``, or when the
benchmark disconnects, the harness thread is stopped and the one `EpisodeResult` is built (in ``finally``): the status
and counters are the harness's own, the stages the benchmark's verdict from its episode_end metrics (``stages``,
else ``success``; none after a disconnect). It goes to `results` and, with `ServerOptions.out`, to
``results.jsonl`` there beside the episode's trace, whose last records are the server's settings (``server``:
the reasoner, the VLM's model and endpoint, the inner WAM) and the result.
"""

from __future__ import annotations

import json
import os
import queue
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from harnesswam._optional import require
from harnesswam.errors import UserError, WAMProtocolError
from harnesswam.integrations.forwarding import BenchmarkEnded, BenchmarkGone, ForwardingEnv, hold, public_url
from harnesswam.types import EpisodeResult, ExitStatus, Observation
from harnesswam.wam.vla_eval import EPISODE_KEY, VlaEvalMapping
from harnesswam.wam.websocket import SIM_STATE_KEY

_base = require("vla_eval.model_servers.base", "vla-eval")
_specs = require("vla_eval.specs", "vla-eval")

DEFAULT_STEP_BUDGET = 300  # control steps when neither the options nor the task give a budget (vla-eval's default)
DEFAULT_ACT_TIMEOUT_S = 60.0  # seconds the harness may take for one action (Task Manager calls and the WAM included)
STOP_TIMEOUT_S = 30.0  # seconds a stopped harness thread may take to unwind before the result is written without it
METHOD = "harnesswam"
ENDED = "the benchmark ended the episode"


@dataclass(frozen=True)
class ServerOptions:
    """What every episode served shares."""

    wam: Any = None  # a wam.websocket.RemoteWAM; None: the scripted executor over a mirror world (oracle)
    reasoner: str = "embedded"  # the Task Manager's reasoner: embedded (RGB perception) | vlm (an OpenAI server)
    vlm: Any = None  # a manager.reasoners.vlm.VLMConfig when reasoner is "vlm", else None
    failures: bool = True  # the mirrored scripted executor's injected failures on (at `failure_scale` x its rates)
    failure_scale: float = 1.0
    progress_checkpoint: Path | None = None  # None: the shipped tabletop checkpoint
    out: Path | None = None  # where results.jsonl and the traces go (None: results kept in memory only)
    step_budget: int | None = None  # None: the task's max_steps, the tabletop task's budget, or DEFAULT_STEP_BUDGET
    act_timeout: float = DEFAULT_ACT_TIMEOUT_S
    keyframe_size: int = 128  # side of the keyframe images in traces (0: none)
    mapping: VlaEvalMapping = field(default_factory=VlaEvalMapping)  # the observation keys (vla-eval's own)

    def __post_init__(self) -> None:
        self.manager_options()  # an unknown reasoner, or vlm without a server, is refused here
        if self.reasoner != "vlm" and self.vlm is not None:
            raise UserError(f"a VLM server config is for the vlm reasoner, not the {self.reasoner!r} one")
        if self.vlm is not None:
            from harnesswam.manager.reasoners.vlm import VLMConfig

            if not isinstance(self.vlm, VLMConfig):
                raise UserError(f"ServerOptions.vlm must be a VLMConfig or None, got {type(self.vlm).__name__}")
        if self.step_budget is not None and (type(self.step_budget) is not int or self.step_budget <= 0):
            raise UserError(f"the step budget must be a positive int, got {self.step_budget!r}")
        if not (isinstance(self.act_timeout, int | float) and 0 < self.act_timeout < float("inf")):
            raise UserError(f"the action timeout must be a positive number of seconds, got {self.act_timeout!r}")

    def manager_options(self) -> Any:
        """What `eval.episodes.task_manager` takes: the `EpisodeOptions` of this reasoner."""
        from harnesswam.eval.episodes import EpisodeOptions

        return EpisodeOptions(reasoner=self.reasoner, vlm=self.vlm)

    def settings(self) -> dict[str, Any]:
        """What each episode's trace records of the server (its ``server`` record): the reasoner, the VLM's model
        and endpoint (never a key), the inner WAM and the budgets."""
        vlm = None
        if self.vlm is not None:
            vlm = {"model": self.vlm.model, "base_url": public_url(self.vlm.base_url), "vision": self.vlm.vision}
        wam = "scripted (oracle, mirror world)" if self.wam is None else self.wam.url
        return {"protocol": "vla-eval", "reasoner": self.reasoner, "vlm": vlm, "wam": wam,
                "step_budget": self.step_budget, "act_timeout": self.act_timeout}  # fmt: skip

    @property
    def needs_sim_state(self) -> bool:
        """Whether the inner WAM is an oracle reading the benchmark's simulator state."""
        return self.wam is None or self.wam.oracle


_END = object()  # put in the observation queue: the episode is over
_FINISHED = object()  # put in the action queue: the harness returned


class MirrorExecutor:
    """The scripted executor (ORACLE) of a mirror `TabletopSim` that each reset and infer overwrites with the
    benchmark's latest simulator state."""

    def __init__(self, session: Session, task: str, seed: int, failures: Any) -> None:
        from harnesswam.envs.tabletop.core import TabletopSim
        from harnesswam.envs.tabletop.env import TabletopPrivileged
        from harnesswam.envs.tabletop.executor import ScriptedExecutor

        self._session, self._sim = session, TabletopSim(task, render=False)
        self._sim.reset(seed)
        self._executor = ScriptedExecutor(TabletopPrivileged(self._sim), failures=failures, seed=seed)

    @property
    def metadata(self) -> dict[str, Any]:
        return {**self._executor.metadata, "oracle": True}

    def _sync(self) -> None:
        self._sim.set_world_state(self._session.sim_state)

    def reset(self, prompt: str) -> None:
        self._sync()
        self._executor.reset(prompt)

    def infer(self, obs: Observation) -> Any:
        self._sync()
        return self._executor.infer(obs)


class Session:
    """One vla-eval episode: its harness thread, the two queues between it and the server, and its result."""

    def __init__(self, server: HarnessModelServer, task: Mapping[str, Any], number: int) -> None:
        self.server, self.options, self.task, self.number = server, server.options, dict(task), number
        self._obs: queue.Queue[Any] = queue.Queue()
        self._actions: queue.Queue[Any] = queue.Queue()
        self._ended: str | None = None  # why the episode is over, once it is
        self._thread: threading.Thread | None = None
        self._built: tuple[Any, Any] | None = None  # (harness, wam) once built
        self.sim_state: dict[str, Any] | None = None  # the latest forwarded simulator state (inner WAM only)
        self.episode: dict[str, Any] = {}
        self.outcome: Any = None  # the harness's LoopOutcome
        self.failure = ""  # why the thread stopped without an outcome
        self.last: Observation | None = None
        self.sent = 0  # the harness's actions handed to the benchmark (holds not counted)
        self.t0 = time.perf_counter()

    # ----- server side (vla-eval's worker threads) -----------------------------------------------------------------
    def act(self, payload: Mapping[str, Any], step: int) -> np.ndarray:
        """The action answering observation `payload` (the `step`-th of the episode): the harness's next one, or a
        hold once it has finished."""
        obs = self.options.mapping.observation(payload, step)
        if self.options.needs_sim_state:
            state = payload.get(SIM_STATE_KEY)
            if not isinstance(state, dict):
                raise WAMProtocolError(
                    f"the inner scripted executor (oracle) needs the benchmark's simulator state under "
                    f"{SIM_STATE_KEY!r} in every observation: TabletopBenchmark(send_sim_state=True)"
                )
            self.sim_state = state
        self.last = obs
        if self._ended is not None:
            raise WAMProtocolError(f"the episode is over ({self._ended})")
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, args=(payload, obs), daemon=True,
                                            name=f"harness-episode-{self.number}")  # fmt: skip
            self._thread.start()
        elif not self._thread.is_alive() and self._actions.empty():
            return hold(obs)
        else:
            self._obs.put(obs)
        try:
            item = self._actions.get(timeout=self.options.act_timeout)
        except queue.Empty:
            self.stop(f"the harness gave no action within {self.options.act_timeout:g} s")
            raise WAMProtocolError(f"the harness gave no action within {self.options.act_timeout:g} s") from None
        if item is _FINISHED:
            return hold(obs)
        self.sent += 1
        return item

    def stop(self, reason: str) -> None:
        """End the episode: the harness's next `exchange` raises."""
        if self._ended is None:
            self._ended = reason
        self._obs.put(_END)

    def finish(self, metrics: Mapping[str, Any] | None, why: str = "") -> EpisodeResult:
        """Stop the harness thread (bounded) and build, record and return the one result of the episode; `metrics`
        is None when the benchmark gave no episode_end (`why`: what happened instead)."""
        self.stop(ENDED if metrics is not None else why or "the benchmark disconnected")
        if self._thread is not None:
            self._thread.join(STOP_TIMEOUT_S)
        harness = self._built[0] if self._built is not None else None
        result = None
        try:
            result = self._result(metrics, harness)
        finally:
            if harness is not None:
                if result is not None:
                    harness.trace.write("server", result.steps, **self.options.settings())
                    harness.trace.write("result", result.steps, result=result.to_json())
                harness.trace.close()
        self.server.record(result)
        return result

    # ----- the harness thread --------------------------------------------------------------------------------------
    def exchange(self, action: np.ndarray) -> Observation:
        """Hand `action` to the server side and wait for the benchmark's next observation (`ForwardingEnv.step`)."""
        if self._ended is None:
            self._actions.put(action)
        item = self._obs.get() if self._ended is None else _END
        if item is _END:
            step = self.sent  # the benchmark applied every action handed to it
            if self._ended == ENDED:
                raise BenchmarkEnded(f"the benchmark ended the episode at step {step}, before the harness finished")
            raise BenchmarkGone(f"{self._ended} at step {step}")
        return item

    def _run(self, payload: Mapping[str, Any], first: Observation) -> None:
        wam = None
        try:
            env, wam, harness = self._build(payload, first)
            self.outcome = harness.run(env, wam, first)
        except BaseException as exc:  # recorded in the result; the thread ends here
            self.failure = f"{type(exc).__name__}: {exc}"
        finally:
            try:
                if wam is not None and hasattr(wam, "close"):
                    wam.close()
            finally:
                self._actions.put(_FINISHED)

    def _build(self, payload: Mapping[str, Any], first: Observation) -> tuple[ForwardingEnv, Any, Any]:
        """The env, the inner WAM and the harness of this episode (module docstring)."""
        from harnesswam.eval.episodes import task_manager
        from harnesswam.progress.estimator import ProgressEstimator
        from harnesswam.runtime.baselines import make_runner
        from harnesswam.runtime.config import preset
        from harnesswam.runtime.trace import Trace
        from harnesswam.skills.capabilities import CapabilityProfile

        options = self.options
        announced = payload.get(EPISODE_KEY)
        self.episode = dict(announced) if isinstance(announced, Mapping) else {}
        task_id = str(self.episode.get("task") or self.task.get("task_id") or self.task.get("name") or "vla-eval")
        instruction = next((v for v in (payload.get(options.mapping.prompt_key or ""), self.task.get("prompt"),
                            self.task.get("task_description"), self.task.get("instruction"))
                            if isinstance(v, str) and v.strip()), None)  # fmt: skip
        if instruction is None:
            raise UserError("the episode has no instruction: neither the observation's task_description nor the task's "
                            "prompt / task_description / instruction is a non-empty string")  # fmt: skip
        env = ForwardingEnv(self, task_id, instruction, self._budget(task_id), first)
        if options.wam is None:
            if not isinstance(self.episode.get("task"), str) or type(self.episode.get("seed")) is not int:
                raise UserError(
                    f"the inner scripted executor (oracle) mirrors the benchmark's episode, named under "
                    f"{EPISODE_KEY!r} ({{task, seed}}) in its observations: TabletopBenchmark(send_sim_state=True)"
                )
            wam = MirrorExecutor(self, self.episode["task"], self.episode["seed"], self._failure_config())
        elif options.wam.oracle:
            episode = {"task": task_id, "seed": self.seed}
            wam = options.wam.client(sim_state=lambda: self.sim_state, episode=episode, connect=False)
        else:
            wam = options.wam.client(connect=False)
        trace = Trace(self._trace_path(task_id), keyframe_size=options.keyframe_size)
        progress = ProgressEstimator(self.server.checkpoint)  # its own estimator: it is reset at every node
        manager = task_manager(METHOD, options.manager_options(), None)  # embedded (RGB perception) or the VLM
        harness = make_runner(METHOD, manager, progress, CapabilityProfile.scripted_tabletop(), preset(METHOD), trace)
        self._built = (harness, wam)
        return env, wam, harness

    @property
    def seed(self) -> int:
        """The episode's seed: announced by our benchmark, else the task's seed or episode index, else 0."""
        for value in (self.episode.get("seed"), self.task.get("seed"), self.task.get("episode_idx")):
            if type(value) is int and value >= 0:
                return value
        return 0

    def _budget(self, task_id: str) -> int:
        if self.options.step_budget is not None:
            return self.options.step_budget
        if type(self.task.get("max_steps")) is int and self.task["max_steps"] > 0:
            return self.task["max_steps"]
        from harnesswam.envs.tabletop.tasks import TASKS

        return TASKS[task_id].step_budget if task_id in TASKS else DEFAULT_STEP_BUDGET

    def _failure_config(self) -> Any:
        from harnesswam.envs.tabletop.executor import FailureConfig

        if not self.options.failures:
            return FailureConfig.off()
        try:
            return FailureConfig.scaled(self.options.failure_scale)
        except ValueError as exc:
            raise UserError(str(exc)) from None

    def _trace_path(self, task_id: str) -> Path | None:
        if self.options.out is None:
            return None
        self.options.out.mkdir(parents=True, exist_ok=True)
        return self.options.out / f"{self.number:04d}__{task_id.replace('/', '__')}__s{self.seed}.trace.jsonl"

    def _result(self, metrics: Mapping[str, Any] | None, harness: Any) -> EpisodeResult:
        outcome = self.outcome
        stages = _stages(metrics)
        if outcome is not None:
            status, reason = outcome.status, outcome.reason
        elif self._thread is not None and self._thread.is_alive():
            status, reason = ExitStatus.ERROR, f"the harness did not stop within {STOP_TIMEOUT_S:g} s of {self._ended}"
        elif self._thread is None:
            status, reason = ExitStatus.ERROR, f"the episode ended before its first observation ({self._ended})"
        else:
            status, reason = ExitStatus.ERROR, f"the harness could not run: {self.failure or 'unknown'}"
        trace = harness.trace.path if harness is not None else None
        return EpisodeResult(
            task=self.episode.get("task") or str(self.task.get("task_id") or self.task.get("name") or "vla-eval"),
            seed=self.seed, method=METHOD, ablation="", status=status, reason=reason, stages=stages,
            steps=self.sent,  # the harness's actions the benchmark received: the last may end the episode
            wall_time=time.perf_counter() - self.t0,
            manager_calls=outcome.manager_calls if outcome is not None else 0,
            recoveries=outcome.recoveries if outcome is not None else 0,
            replans=outcome.replans if outcome is not None else 0,
            trace=str(trace) if trace is not None else None,
        )  # fmt: skip


def _stages(metrics: Mapping[str, Any] | None) -> dict[str, bool]:
    """The benchmark's verdict from its episode_end metrics: its ``stages`` map, else ``success``, else none."""
    if not isinstance(metrics, Mapping):
        return {}
    inner = metrics.get("metrics") if isinstance(metrics.get("metrics"), Mapping) else metrics
    stages = inner.get("stages")
    if isinstance(stages, Mapping) and all(isinstance(k, str) and k for k in stages):
        return {k: bool(v) for k, v in stages.items()}
    if isinstance(inner.get("success"), bool | int | float):
        return {"success": bool(inner["success"])}
    return {}


class HarnessModelServer(_base.ModelServer):
    """The harness as a vla-eval model server (module docstring); `results` holds every episode's result."""

    def __init__(self, options: ServerOptions | None = None) -> None:
        from harnesswam.progress.checkpoint import load_checkpoint

        self.options = options or ServerOptions()
        self.checkpoint = load_checkpoint(self.options.progress_checkpoint)  # loaded before the server listens
        self.results: list[EpisodeResult] = []
        self._sessions: dict[str, Session] = {}
        self._count = 0
        self._lock = threading.Lock()  # the results list and file

    async def on_episode_start(self, config: dict[str, Any], ctx: Any) -> None:
        anyio = require("anyio", "vla-eval")
        old = self._sessions.pop(ctx.session_id, None)
        if old is not None:  # an episode_start without an episode_end: that episode is over
            await anyio.to_thread.run_sync(old.finish, None, "the benchmark started another episode")
        task = config.get("task") if isinstance(config.get("task"), Mapping) else {}
        self._count += 1
        self._sessions[ctx.session_id] = Session(self, task, self._count)

    async def on_observation(self, obs: dict[str, Any], ctx: Any) -> None:
        anyio = require("anyio", "vla-eval")
        session = self._sessions.get(ctx.session_id)
        if session is None:
            raise WAMProtocolError("an observation before episode_start: the harness serves whole episodes")
        action = await anyio.to_thread.run_sync(session.act, obs, ctx.step)
        await ctx.send_action({"actions": action})

    async def on_episode_end(self, result: dict[str, Any], ctx: Any) -> None:
        """A real episode_end carries the benchmark's metrics; vla-eval calls this with ``{}`` on a disconnect."""
        anyio = require("anyio", "vla-eval")
        session = self._sessions.pop(ctx.session_id, None)
        if session is not None:
            metrics = result if isinstance(result, Mapping) and "metrics" in result else None
            await anyio.to_thread.run_sync(session.finish, metrics)

    def record(self, result: EpisodeResult) -> None:
        """Keep `result` and append it to ``results.jsonl`` under `out` (flushed and synced)."""
        with self._lock:
            self.results.append(result)
            if self.options.out is not None:
                self.options.out.mkdir(parents=True, exist_ok=True)
                with open(self.options.out / "results.jsonl", "a", encoding="utf-8") as f:
                    f.write(json.dumps(result.to_json(), sort_keys=True) + "\n")
                    f.flush()
                    os.fsync(f.fileno())

    def get_observation_params(self) -> dict[str, Any]:
        return {"send_sim_state": True} if self.options.needs_sim_state else {}

    def get_action_spec(self) -> dict[str, Any]:
        from harnesswam.integrations.vla_eval_server import JOINT_SPEC

        return {"joints": _specs.DimSpec("joints", 7, JOINT_SPEC), "gripper": _specs.GRIPPER_01}

    def get_observation_spec(self) -> dict[str, Any]:
        from harnesswam.integrations.vla_eval_server import STATE_SPEC

        m = self.options.mapping
        spec = {camera: _specs.IMAGE_RGB for camera in (m.agent_camera, m.wrist_camera) if camera is not None}
        return {**spec, "state": _specs.DimSpec("state", 8, STATE_SPEC), "language": _specs.LANGUAGE}
