"""HarnessWAM as a RoboMemArena policy adapter (`HarnessPolicyAdapter`; docs/libero.md, "HarnessWAM inside
RoboMemArena's runner"): the whole harness (Task Manager, progress model, inner WAM, recovery) behind RoboMemArena's
``BasePolicyAdapter`` contract, ``reset()`` and ``infer_actions(obs, prompt, resize_size) -> [horizon, 7]``.

RoboMemArena is not a dependency: when its ``policy_adapter`` module is importable (its runner puts
``evaluation_benchmark/scripts`` on the path and imports it before loading an adapter), `HarnessPolicyAdapter`
subclasses its ``BasePolicyAdapter``, which its ``load_policy_adapter`` checks; without it the class stands alone
with the same two methods. The runner loads ``harnesswam.integrations.robomemarena:build_adapter`` (or a user's file
whose ``build_adapter`` returns one) with ``--adapter-kwargs``.

Control is inverted as in `harness_server`: one harness episode per runner episode on a worker thread, against a
`LiberoForwardingEnv` whose `step` hands the action out and blocks until the runner's next observation. Each
``infer_actions`` maps the raw LIBERO observation (`observation`: both views flipped upright and resized, q = the 7
arm joints, u = finger gap / 0.08 m) and returns ONE row, the harness's next action in LIBERO's action space (7-d
OSC_POSE delta + gripper, -1 open / +1 close): the runner executes ``actions[:replan_steps]``, so it asks again
after every step and the harness sees every observation (a longer chunk would hide the observations in between
from its progress model, stall detection and recovery). Once the harness has finished, each call returns a hold
(a zero delta, the gripper as last commanded). Recovery's `drive_to` cannot use joint control inside someone else's
runner (its controller is OSC_POSE): it drives the end effector back to the pose observed when the arm was at the
target joints (null-space posture aside), in OSC steps, up and across before down.

``reset()`` (the runner calls it before every episode) and ``close()`` end any running harness episode; the next
``infer_actions`` starts a fresh one whose instruction is that call's ``prompt``. A different ``prompt`` mid-episode
ends the running episode (its result says so) and starts a new one with the new instruction from that observation.
Each episode's one `EpisodeResult` (status and counters the harness's own; no stages: the runner keeps its own
verdict, CSR / TSR) goes to `results` and, with ``out``, to ``results.jsonl`` there beside the episode's trace.
"""

from __future__ import annotations

import importlib
import json
import os
import queue
import sys
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from harnesswam.errors import UserError, WAMProtocolError
from harnesswam.integrations.forwarding import BenchmarkEnded, ForwardingEnv
from harnesswam.types import EmbodimentState, EpisodeResult, ExitStatus, Observation

METHOD = "harnesswam"
DEFAULT_STEP_BUDGET = 3000  # RoboMemArena's --max-steps default for tasks 2..26: pass the runner's own
DEFAULT_ACT_TIMEOUT_S = 60.0  # seconds the harness may take for one action (Task Manager calls and the WAM included)
STOP_TIMEOUT_S = 30.0  # seconds a stopped harness thread may take to unwind before the result is written without it
N_JOINTS, MAX_FINGER_GAP = 7, 0.08  # as envs/libero/core.py: the Panda's arm joints, m between open fingers
POS_SCALE, ROT_SCALE = 0.05, 0.5  # LIBERO's OSC_POSE: m and rad per step at a full command of 1
DRIVE_TOL_POS, DRIVE_TOL_ROT, GRIPPER_STEPS = 0.005, 0.03, 15  # drive_to stops within 5 mm and 0.03 rad
EMPTY_OPENING = 0.1  # fingers commanded closed and still this far apart are on something (shut on nothing: ~0)
# the raw observation's keys (LIBERO's OffScreenRenderEnv); each view also under the alias RoboMemArena reads
AGENT_KEYS = ("agentview_image", "agentview_rgb")
WRIST_KEYS = ("robot0_eye_in_hand_image", "wrist_image")
JOINTS_KEY, GRIPPER_KEY, EEF_POS_KEY, EEF_QUAT_KEY = (
    "robot0_joint_pos", "robot0_gripper_qpos", "robot0_eef_pos", "robot0_eef_quat")  # fmt: skip


def _base() -> type:
    """RoboMemArena's ``BasePolicyAdapter`` when its ``policy_adapter`` module is importable, else `object`."""
    module = sys.modules.get("policy_adapter")
    if module is None:
        try:
            module = importlib.import_module("policy_adapter")
        except ImportError:
            return object
    base = getattr(module, "BasePolicyAdapter", None)
    return base if isinstance(base, type) else object


# ----- observations --------------------------------------------------------------------------------------------------
def _pick(raw: Mapping[str, Any], keys: tuple[str, ...]) -> Any:
    for key in keys:
        if key in raw:
            return raw[key]
    present = ", ".join(sorted(map(str, raw))) or "none"
    raise UserError(f"the RoboMemArena observation has no {' / '.join(map(repr, keys))} (keys present: {present})")


def _image(raw: Mapping[str, Any], keys: tuple[str, ...], size: int) -> np.ndarray:
    """A view flipped upright (LIBERO renders upside down), padded to a square and resized to `size` (nearest)."""
    img = np.asarray(_pick(raw, keys))
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8 or 0 in img.shape:
        raise UserError(f"the observation's {keys[0]!r} must be an HxWx3 uint8 image, got {img.dtype} {img.shape}")
    img = img[::-1]
    h, w, _ = img.shape
    side = max(h, w)
    square = np.zeros((side, side, 3), dtype=np.uint8)
    top, left = (side - h) // 2, (side - w) // 2
    square[top : top + h, left : left + w] = img
    index = ((np.arange(size) + 0.5) * side / size).astype(int)  # each output pixel's centre
    return np.ascontiguousarray(square[index][:, index])


def _vector(raw: Mapping[str, Any], key: str, n: int) -> np.ndarray:
    v = np.asarray(_pick(raw, (key,)), dtype=np.float64).reshape(-1)
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise UserError(f"the observation's {key!r} must be {n} finite numbers, got {v.tolist()}")
    return v


def observation(raw: Any, resize_size: int, step: int) -> tuple[Observation, tuple[np.ndarray, np.ndarray]]:
    """Our `Observation` of a raw RoboMemArena (LIBERO) observation, and the end effector's (position, rotation
    matrix) from it (what `LiberoForwardingEnv.drive_to` steers)."""
    if not isinstance(raw, Mapping):
        raise UserError(f"a RoboMemArena observation is a dict of LIBERO's keys, got {type(raw).__name__}")
    if type(resize_size) is not int or not 16 <= resize_size <= 1024:
        raise UserError(f"resize_size must be an int in 16..1024 pixels, got {resize_size!r}")
    agent, wrist = _image(raw, AGENT_KEYS, resize_size), _image(raw, WRIST_KEYS, resize_size)
    q = _vector(raw, JOINTS_KEY, N_JOINTS)
    fingers = _vector(raw, GRIPPER_KEY, 2)
    u = float(np.clip((fingers[0] - fingers[1]) / MAX_FINGER_GAP, 0.0, 1.0))
    pose = _vector(raw, EEF_POS_KEY, 3), _rotation(_vector(raw, EEF_QUAT_KEY, 4))
    return Observation(agent_rgb=agent, wrist_rgb=wrist, q=q, u=u, step=step), pose


def _rotation(quat_xyzw: np.ndarray) -> np.ndarray:
    """The rotation matrix of robosuite's (x, y, z, w) quaternion."""
    x, y, z, w = quat_xyzw / np.linalg.norm(quat_xyzw)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])  # fmt: skip


def hold(grip: float) -> np.ndarray:
    """The LIBERO action that keeps the arm where it is: no motion, the gripper as last commanded."""
    return np.array([0.0] * 6 + [grip])


# ----- the env of an episode -------------------------------------------------------------------------------------
class LiberoForwardingEnv(ForwardingEnv):
    """`ForwardingEnv` in LIBERO's OSC_POSE action space: recovery drives the end effector, not the joints."""

    def drive_to(self, target: EmbodimentState, max_steps: int) -> Observation:
        """OSC steps toward the end-effector pose observed when the arm was nearest `target`'s joints (the gripper
        opened or closed as target.u says, kept closed on a held object: `envs.libero.core.drive_grip`): up to the
        higher of the two heights first, across, then down (a straight line from a stalled grasp would sweep through
        whatever stands between), until within DRIVE_TOL_POS / DRIVE_TOL_ROT of the pose, or `max_steps` steps in
        all."""
        from harnesswam.envs.libero.core import drive_grip
        from harnesswam.envs.libero.executor import _rotvec

        episode: _Episode = self._session  # type: ignore[assignment]
        goal_pos, goal_rot, grip_then = episode.pose_near(np.asarray(target.q, dtype=np.float64))
        start = episode.pose[0]
        z = max(start[2], goal_pos[2])
        waypoints = [np.array([start[0], start[1], z]), np.array([goal_pos[0], goal_pos[1], z]), goal_pos]
        # The fingers were closed on something at the checkpoint (commanded closed, stopped apart) and still are.
        holding = grip_then > 0 and episode.grip > 0 and self._obs.u >= EMPTY_OPENING
        grip, k = drive_grip(target.u, holding), 0
        for i, way in enumerate(waypoints):
            last = i == len(waypoints) - 1
            while k < max(0, int(max_steps)):
                pos, rot = episode.pose
                dp, dr = way - pos, _rotvec(goal_rot @ rot.T)
                gripped = (self._obs.u >= 0.5) == (grip < 0) or k >= GRIPPER_STEPS
                tol = DRIVE_TOL_POS if last else 4 * DRIVE_TOL_POS
                if np.linalg.norm(dp) < tol and (not last or (np.linalg.norm(dr) < DRIVE_TOL_ROT and gripped)):
                    break
                move = np.concatenate([np.clip(dp / POS_SCALE, -1, 1), np.clip(dr / ROT_SCALE, -1, 1), [grip]])
                self.step(move)
                k += 1
        return self._obs


_END = object()  # put in the observation queue: the episode is over
_FINISHED = object()  # put in the action queue: the harness returned


class _Episode:
    """One runner episode: its harness thread, the two queues between it and the runner, and its result."""

    def __init__(self, adapter: HarnessPolicyAdapter, instruction: str, number: int) -> None:
        self.adapter, self.instruction, self.number = adapter, instruction, number
        self._obs: queue.Queue[Any] = queue.Queue()
        self._actions: queue.Queue[Any] = queue.Queue()
        self._ended: str | None = None
        self._thread: threading.Thread | None = None
        self.harness: Any = None
        self.outcome: Any = None
        self.failure = ""
        self.sent = 0  # the harness's actions handed to the runner (holds not counted)
        self.grip = -1.0  # the last gripper command handed out
        self.pose: tuple[np.ndarray, np.ndarray] = (np.zeros(3), np.eye(3))
        # (q, position, rotation, the gripper command that observation was taken under) per observation
        self._poses: list[tuple[np.ndarray, np.ndarray, np.ndarray, float]] = []
        self.t0 = time.perf_counter()

    # ----- the runner's side ------------------------------------------------------------------------------------
    def act(self, obs: Observation, pose: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        if self._ended is not None:
            raise WAMProtocolError(f"the episode is over ({self._ended})")
        self.pose = pose
        self._poses.append((np.asarray(obs.q), *pose, self.grip))
        if self._thread is None:
            env, wam, self.harness = self.adapter._build(self, obs)
            self._thread = threading.Thread(target=self._run, args=(env, wam, obs), daemon=True,
                                            name=f"harness-episode-{self.number}")  # fmt: skip
            self._thread.start()
        elif self.finished:
            return hold(self.grip)
        else:
            self._obs.put(obs)
        timeout = self.adapter.act_timeout
        try:
            item = self._actions.get(timeout=timeout)
        except queue.Empty:
            self.stop(f"the harness gave no action within {timeout:g} s")
            raise WAMProtocolError(f"the harness gave no action within {timeout:g} s") from None
        if item is _FINISHED:
            return hold(self.grip)
        self.sent += 1
        self.grip = float(item[-1])
        return item

    @property
    def finished(self) -> bool:
        return self._thread is not None and not self._thread.is_alive() and self._actions.empty()

    def pose_near(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """The end-effector pose observed when the arm's joints were nearest `q` this episode, and the gripper
        command in effect then."""
        if q.shape != (N_JOINTS,) or not np.all(np.isfinite(q)):
            raise ValueError(f"drive_to: a LIBERO target has {N_JOINTS} finite joints, got {q.tolist()}")
        _, pos, rot, grip = min(self._poses, key=lambda p: float(np.max(np.abs(p[0] - q))))
        return pos, rot, grip

    def stop(self, reason: str) -> None:
        if self._ended is None:
            self._ended = reason
        self._obs.put(_END)

    def finish(self, reason: str) -> EpisodeResult | None:
        """Stop the harness thread (bounded) and build, record and return the episode's one result (None if the
        episode never had a first observation)."""
        self.stop(reason)
        if self._thread is None:
            return None
        self._thread.join(STOP_TIMEOUT_S)
        result = None
        try:
            result = self._result()
        finally:
            if self.harness is not None:
                if result is not None:
                    self.harness.trace.write("adapter", result.steps, **self.adapter.settings())
                    self.harness.trace.write("result", result.steps, result=result.to_json())
                self.harness.trace.close()
        self.adapter._record(result)
        return result

    # ----- the harness thread ------------------------------------------------------------------------------------
    def exchange(self, action: np.ndarray) -> Observation:
        """Hand `action` to the runner and wait for its next observation (`ForwardingEnv.step`)."""
        if self._ended is None:
            self._actions.put(np.asarray(action, dtype=np.float64).copy())
        item = self._obs.get() if self._ended is None else _END
        if item is _END:
            raise BenchmarkEnded(f"{self._ended} at step {self.sent}, before the harness finished")
        return item

    def _run(self, env: Any, wam: Any, first: Observation) -> None:
        try:
            self.outcome = self.harness.run(env, wam, first)
        except BaseException as exc:  # recorded in the result; the thread ends here
            self.failure = f"{type(exc).__name__}: {exc}"
        finally:
            try:
                if wam is not self.adapter.wam and hasattr(wam, "close"):
                    wam.close()  # a client made for this episode
            finally:
                self._actions.put(_FINISHED)

    def _result(self) -> EpisodeResult:
        outcome = self.outcome
        if outcome is not None:
            status, reason = outcome.status, outcome.reason
        elif self._thread is not None and self._thread.is_alive():
            status, reason = ExitStatus.ERROR, f"the harness did not stop within {STOP_TIMEOUT_S:g} s of {self._ended}"
        else:
            status, reason = ExitStatus.ERROR, f"the harness could not run: {self.failure or 'unknown'}"
        trace = self.harness.trace.path if self.harness is not None else None
        return EpisodeResult(
            task=self.adapter.task, seed=self.number, method=METHOD, ablation="", status=status, reason=reason,
            stages={}, steps=self.sent, wall_time=time.perf_counter() - self.t0,
            manager_calls=outcome.manager_calls if outcome is not None else 0,
            recoveries=outcome.recoveries if outcome is not None else 0,
            replans=outcome.replans if outcome is not None else 0,
            trace=str(trace) if trace is not None else None, labels=self.adapter.labels,
        )  # fmt: skip


# ----- the adapter ---------------------------------------------------------------------------------------------------
class HarnessPolicyAdapter(_base()):  # type: ignore[misc]
    """HarnessWAM behind RoboMemArena's policy-adapter contract (module docstring); `results` holds every episode's
    result."""

    def __init__(
        self,
        wam: Any = None,
        progress: Any = None,
        vlm: Any = None,
        perceiver: Callable[[Observation], Any] | None = None,
        reader: Callable[[str], Any] | None = None,
        profile: Any = None,
        config: Any = None,
        out: str | Path | None = None,
        task: str = "robomemarena",
        step_budget: int = DEFAULT_STEP_BUDGET,
        act_timeout: float = DEFAULT_ACT_TIMEOUT_S,
        keyframe_size: int = 128,
        labels: tuple[str, ...] = (),
    ) -> None:
        """`wam`: the inner WAM (a `WAM`, or a `wam.websocket.RemoteWAM` a client is made of per episode, e.g. an
        openpi pi0.5 LIBERO server); `progress`: a `ProgressModel`; the Task Manager's reasoner: `vlm` (a
        `VLMConfig`; a vision model reads the views, a text-only one reads `perceiver`'s percept) or the embedded
        reasoner over `perceiver` (obs -> Percept) with `reader` (default: the grounded reader); `profile`: the
        inner WAM's `CapabilityProfile` (default: the LIBERO skills); `config`: a `HarnessConfig` (default: the
        harnesswam preset); `labels`: what every result carries (e.g. an oracle perceiver's label)."""
        if wam is None or not (hasattr(wam, "client") or (hasattr(wam, "infer") and hasattr(wam, "reset"))):
            raise UserError(f"pass wam=: a WAM (reset, infer) or a RemoteWAM to a policy server, got {wam!r}")
        if getattr(wam, "oracle", False) is True and hasattr(wam, "client"):
            raise UserError("the served scripted executor (keys 'harnesswam') mirrors tabletop worlds only")
        if progress is None or not (hasattr(progress, "reset") and hasattr(progress, "push")):
            raise UserError(f"pass progress=: a ProgressModel (reset, push), got {progress!r}; the shipped "
                            "tabletop estimator is out of domain on LIBERO scenes")  # fmt: skip
        if vlm is None and perceiver is None:
            raise UserError(
                "pass vlm= (a VLMConfig; a vision model reads the views) or perceiver= (obs -> Percept, for the "
                "embedded reasoner): RoboMemArena's runner gives no simulator state to read"
            )
        if vlm is not None:
            from harnesswam.manager.reasoners.vlm import VLMConfig

            if not isinstance(vlm, VLMConfig):
                raise UserError(f"vlm must be a VLMConfig, got {type(vlm).__name__}")
            if not vlm.vision and perceiver is None:
                raise UserError("a text-only VLM (vision=False) reads a perceiver's description: pass perceiver=")
        if perceiver is not None and not callable(perceiver):
            raise UserError(f"perceiver must be callable (obs -> Percept), got {perceiver!r}")
        if type(step_budget) is not int or step_budget <= 0:
            raise UserError(f"step_budget must be a positive int, got {step_budget!r}")
        if not (isinstance(act_timeout, int | float) and 0 < act_timeout < float("inf")):
            raise UserError(f"act_timeout must be a positive number of seconds, got {act_timeout!r}")
        from harnesswam.runtime.config import preset
        from harnesswam.skills.capabilities import CapabilityProfile

        self.wam, self.progress, self.vlm, self.perceiver, self.reader = wam, progress, vlm, perceiver, reader
        self.profile = profile or CapabilityProfile.scripted_libero()
        self.config = config or preset(METHOD)
        self.out = Path(out) if out is not None else None
        self.task, self.step_budget, self.act_timeout = str(task), step_budget, float(act_timeout)
        self.keyframe_size, self.labels = keyframe_size, tuple(labels)
        self.results: list[EpisodeResult] = []
        self._episode: _Episode | None = None
        self._count = 0

    # ----- RoboMemArena's contract --------------------------------------------------------------------------------
    def reset(self) -> None:
        """End any running harness episode; the next `infer_actions` starts a fresh one."""
        self._end("the runner reset the episode")

    def infer_actions(self, obs: dict[str, Any], prompt: str, resize_size: int) -> np.ndarray:
        """The harness's next action for `obs` as a [1, 7] float32 chunk in LIBERO's action space (module
        docstring); a hold once the harness has finished."""
        if not isinstance(prompt, str) or not prompt.strip():
            raise UserError(f"the prompt (the episode's instruction) must be a non-empty string, got {prompt!r}")
        episode = self._episode
        if episode is not None and prompt != episode.instruction:
            self._end(f"the runner changed the prompt to {prompt!r}")
            episode = None
        ours, pose = observation(obs, resize_size, episode.sent if episode is not None else 0)
        if episode is None:
            self._count += 1
            episode = self._episode = _Episode(self, prompt, self._count)
        action = episode.act(ours, pose)
        return np.asarray(action, dtype=np.float32).reshape(1, 7)

    def close(self) -> None:
        """End any running harness episode (the runner calls this when it is done with the adapter)."""
        self._end("the runner closed the adapter")

    @property
    def finished(self) -> bool:
        """Whether the running episode's harness has returned (every further action is a hold)."""
        episode = self._episode
        return episode is not None and episode.finished

    # ----- parts --------------------------------------------------------------------------------------------------
    def _end(self, reason: str) -> None:
        episode, self._episode = self._episode, None
        if episode is not None:
            episode.finish(reason)

    def _build(self, episode: _Episode, first: Observation) -> tuple[LiberoForwardingEnv, Any, Any]:
        """The env, the inner WAM and the harness of `episode`."""
        from harnesswam.runtime.baselines import make_runner
        from harnesswam.runtime.trace import Trace

        env = LiberoForwardingEnv(episode, self.task, episode.instruction, self.step_budget, first)
        wam = self.wam.client(connect=False) if hasattr(self.wam, "client") else self.wam
        trace = Trace(self._trace_path(episode.number), keyframe_size=self.keyframe_size)
        try:
            harness = make_runner(METHOD, self._manager(), self.progress, self.profile, self.config, trace)
        except BaseException:
            trace.close()
            raise
        return env, wam, harness

    def _manager(self) -> Any:
        from harnesswam.manager.manager import TaskManager

        if self.vlm is not None:
            from harnesswam.manager.reasoners.vlm import VLMReasoner

            if self.vlm.vision:
                return TaskManager(VLMReasoner(self.vlm))
            from harnesswam.manager.perception.describe import describe_percept

            perceiver = self.perceiver
            return TaskManager(VLMReasoner(self.vlm, describe=lambda obs: describe_percept(perceiver(obs))))
        from harnesswam.manager.grounded import parse_grounded
        from harnesswam.manager.reasoners.embedded import EmbeddedReasoner

        return TaskManager(EmbeddedReasoner(self.perceiver, reader=self.reader or parse_grounded))

    def _trace_path(self, number: int) -> Path | None:
        if self.out is None:
            return None
        self.out.mkdir(parents=True, exist_ok=True)
        return self.out / f"{number:04d}__{self.task.replace('/', '__')}.trace.jsonl"

    def settings(self) -> dict[str, Any]:
        """What each episode's trace records of the adapter (its ``adapter`` record)."""
        vlm = None
        if self.vlm is not None:
            from harnesswam.integrations.forwarding import public_url

            vlm = {"model": self.vlm.model, "base_url": public_url(self.vlm.base_url), "vision": self.vlm.vision}
        wam = getattr(self.wam, "url", None) or type(self.wam).__name__
        perceiver = type(self.perceiver).__name__ if self.perceiver is not None else None
        return {"protocol": "robomemarena", "vlm": vlm, "perceiver": perceiver,
                "wam": wam, "progress": type(self.progress).__name__, "step_budget": self.step_budget}  # fmt: skip

    def _record(self, result: EpisodeResult | None) -> None:
        if result is None:
            return
        self.results.append(result)
        if self.out is not None:
            self.out.mkdir(parents=True, exist_ok=True)
            with open(self.out / "results.jsonl", "a", encoding="utf-8") as f:
                f.write(json.dumps(result.to_json(), sort_keys=True) + "\n")
                f.flush()
                os.fsync(f.fileno())


def build_adapter(**kwargs: Any) -> HarnessPolicyAdapter:
    """RoboMemArena's factory (``--adapter-spec harnesswam.integrations.robomemarena:build_adapter``). From JSON
    ``--adapter-kwargs``: ``wam`` a dict of `RemoteWAM` fields, ``vlm`` a dict of `VLMConfig` fields, ``progress``
    a progress checkpoint path (torch); objects are passed through (a user's file building its own parts)."""
    wam, vlm, progress = kwargs.get("wam"), kwargs.get("vlm"), kwargs.get("progress")
    if isinstance(wam, Mapping):
        from harnesswam.wam.websocket import RemoteWAM

        kwargs["wam"] = RemoteWAM(**wam)
    if isinstance(vlm, Mapping):
        from harnesswam.manager.reasoners.vlm import VLMConfig

        kwargs["vlm"] = VLMConfig(**vlm)
    if isinstance(progress, str | Path):
        from harnesswam.progress.checkpoint import load_checkpoint
        from harnesswam.progress.estimator import ProgressEstimator

        kwargs["progress"] = ProgressEstimator(load_checkpoint(Path(progress)))
    return HarnessPolicyAdapter(**kwargs)
