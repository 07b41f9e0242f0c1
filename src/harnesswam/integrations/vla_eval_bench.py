"""Our tabletop suite as a vla-eval benchmark (`TabletopBenchmark`), so any vla-eval model server runs on it.

In a vla-eval config: ``benchmark: harnesswam.integrations.vla_eval_bench:TabletopBenchmark``. Tasks are our task
ids (``tasks: [tabletop/transfer-bin-v0]`` in the config filters them); episode k of a task is reset at seed
``seed + k``. Each observation is ``{images: {agentview, wrist}, state: [q (7), u], task_description: the
instruction}``; with ``send_sim_state`` (which our served scripted executor asks for in its hello) it also carries
the simulator state and ``{task, seed}`` of the episode. An action is one row ``(8,)``: 7 joint targets (rad) and
the gripper opening in [0, 1], safety-clipped by the env as in every tabletop run. The episode ends when every stage
predicate holds or the task's step budget is spent; its result is the judge's verdict: ``success`` (SR_task),
``sr_sub`` (SR_sub) and the stages by name.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from harnesswam._optional import require
from harnesswam.errors import UserError
from harnesswam.wam.mapping import state_vector
from harnesswam.wam.vla_eval import EPISODE_KEY

_base = require("vla_eval.benchmarks.base", "vla-eval")
_specs = require("vla_eval.specs", "vla-eval")
_render = require("vla_eval.render", "vla-eval")


class TabletopBenchmark(_base.StepBenchmark):
    """The tabletop tasks (all, or `task_ids`) as a vla-eval `StepBenchmark`."""

    render_backends = frozenset({"gpu", "cpu"})

    @classmethod
    def configure_render(cls, mode: str) -> dict[str, str]:
        return _render.configure_mujoco_render(mode)  # cpu: OSMesa; gpu: MUJOCO_GL as set (EGL)

    def __init__(
        self,
        task_ids: list[str] | None = None,
        seed: int = 0,
        image_size: int = 256,
        send_wrist_image: bool = True,
        send_state: bool = True,
        send_sim_state: bool = False,
    ) -> None:
        super().__init__()
        from harnesswam.envs.tabletop.tasks import TASKS

        unknown = [t for t in task_ids or () if t not in TASKS]
        if unknown:
            raise UserError(f"TabletopBenchmark: unknown task ids {unknown}; known: {sorted(TASKS)}")
        if type(seed) is not int or seed < 0:
            raise UserError(f"TabletopBenchmark: seed must be a non-negative int, got {seed!r}")
        self.task_ids = list(task_ids or TASKS)
        self.seed, self.image_size = seed, image_size
        self.send_wrist_image, self.send_state, self.send_sim_state = send_wrist_image, send_state, send_sim_state
        self._episode: Any = None  # the TabletopEpisode of the current task (reused across its episodes)
        self._seed: int | None = None
        self._runs = 0  # episodes reset so far: tells a served executor's mirror one episode from the next

    # ----- tasks and episodes --------------------------------------------------------------------------------------
    def get_tasks(self) -> list[dict[str, Any]]:
        return [{"name": task_id, "suite": "tabletop", "task_id": task_id} for task_id in self.task_ids]

    def reset(self, task: dict[str, Any]) -> Any:
        from harnesswam.envs.tabletop.env import make_tabletop

        task_id = task["task_id"]
        if self._episode is None or self._episode.env.task_id != task_id:
            self.cleanup()
            self._episode = make_tabletop(task_id, image_size=self.image_size)
        self._seed, self._runs = self.seed + int(task.get("episode_idx", 0)), self._runs + 1
        obs = self._episode.env.reset(self._seed)
        self._recorder.record_video(obs.agent_rgb)
        return obs

    def step(self, action: dict[str, Any]) -> Any:
        raw = action.get("actions") if isinstance(action, dict) else None
        row = np.asarray(raw, dtype=np.float64) if isinstance(raw, np.ndarray | list | tuple) else None
        if row is not None and row.ndim == 2 and row.shape[0] == 1:
            row = row[0]
        if row is None or row.shape != (8,) or not np.all(np.isfinite(row)):
            got = "no 'actions'" if row is None else f"shape {row.shape}"
            raise UserError(
                f"TabletopBenchmark: an action is 'actions' of 8 finite values (7 joint targets, gripper), got {got}"
                " (a server replying whole chunks needs chunk_size set)"
            )
        obs = self._episode.env.step(row)
        self._recorder.record_video(obs.agent_rgb)
        stages = self._episode.judge.stage_status()
        done = (bool(stages) and all(stages)) or obs.step >= self._episode.env.step_budget
        reward = float(np.mean(stages)) if stages else 0.0
        return _base.StepResult(obs=obs, reward=reward, done=done, info={})

    def make_obs(self, raw_obs: Any, task: dict[str, Any]) -> dict[str, Any]:
        agent, wrist = raw_obs.views()
        images = {"agentview": agent} | ({"wrist": wrist} if self.send_wrist_image else {})
        out: dict[str, Any] = {"images": images, "task_description": self._episode.env.instruction}
        if self.send_state:
            out["state"] = state_vector(raw_obs)
        if self.send_sim_state:
            from harnesswam.wam.websocket import SIM_STATE_KEY

            out[SIM_STATE_KEY] = self._episode.privileged.world_state()
            out[EPISODE_KEY] = {"task": self._episode.env.task_id, "seed": self._seed, "run": self._runs}
        return out

    def get_step_result(self, step_result: Any) -> dict[str, Any]:
        verdict = self._episode.judge.verdict()
        return {"success": verdict.success, "sr_sub": verdict.sr_sub, "seed": self._seed,
                "stages": dict(zip(verdict.names, verdict.stages, strict=True))}  # fmt: skip

    def get_metric_keys(self) -> dict[str, str]:
        return {"success": "mean", "sr_sub": "mean"}

    def get_metadata(self) -> dict[str, Any]:
        from harnesswam.envs.tabletop.tasks import TASKS

        return {"max_steps": max(TASKS[t].step_budget for t in self.task_ids), "suite": "tabletop"}

    def get_action_spec(self) -> dict[str, Any]:
        from harnesswam.integrations.vla_eval_server import JOINT_SPEC

        return {"joints": _specs.DimSpec("joints", 7, JOINT_SPEC), "gripper": _specs.GRIPPER_01}

    def get_observation_spec(self) -> dict[str, Any]:
        from harnesswam.integrations.vla_eval_server import STATE_SPEC

        spec = {"agentview": _specs.IMAGE_RGB, "language": _specs.LANGUAGE}
        if self.send_wrist_image:
            spec["wrist"] = _specs.IMAGE_RGB
        if self.send_state:
            spec["state"] = _specs.DimSpec("state", 8, STATE_SPEC)
        return spec

    def cleanup(self) -> None:
        if self._episode is not None:
            self._episode.close()
            self._episode = None
