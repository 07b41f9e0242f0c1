"""The gymnasium face of a tabletop episode (ids ``harnesswam/tabletop-<name>-v0``, registered on import of
`harnesswam.envs.tabletop`; see `env.register_gym_envs`).

Observation: a dict of ``agent`` and ``wrist`` (HxWx3 uint8), ``q`` (7 joints, rad) and ``u`` (gripper opening,
shape (1,)). Reward: the fraction of stage predicates met so far (0 for a task without stages); terminated when
all are met; truncated when the task's step budget is spent. Reward and termination are computed from the
episode's judge inside the wrapper; the predicates themselves (privileged) stay out of ``info`` unless the
wrapper is built with ``stage_info=True``, which adds ``info["stage_status"]`` (a tuple of bools) to every step.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from harnesswam.envs.tabletop.env import ACTION_DIM, JOINT_HI, JOINT_LO, N_JOINTS, make_tabletop
from harnesswam.envs.tabletop.spec import TaskDef
from harnesswam.types import Observation


class TabletopGymEnv(gymnasium.Env):
    """`gymnasium.Env` wrapper of one tabletop task."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}  # noqa: RUF012 (gymnasium's convention)

    def __init__(
        self,
        task: str | TaskDef,
        image_size: int = 256,
        render_mode: str | None = None,
        render: bool = True,
        stage_info: bool = False,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if not isinstance(stage_info, bool):
            raise ValueError(f"stage_info must be a bool, got {stage_info!r}")
        self.render_mode = render_mode
        self.stage_info = stage_info  # whether info carries the privileged stage predicates
        episode = make_tabletop(task, image_size=image_size, render=render)
        self._env, self._judge = episode.env, episode.judge
        img = spaces.Box(0, 255, shape=(image_size, image_size, 3), dtype=np.uint8)
        self.observation_space = spaces.Dict({
            "agent": img,
            "wrist": img,
            "q": spaces.Box(-np.pi, np.pi, shape=(N_JOINTS,), dtype=np.float64),
            "u": spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float64),
        })  # fmt: skip
        self.action_space = spaces.Box(
            np.append(JOINT_LO, 0.0), np.append(JOINT_HI, 1.0), shape=(ACTION_DIM,), dtype=np.float64
        )
        self._last: Observation | None = None

    @staticmethod
    def _to_dict(obs: Observation) -> dict[str, np.ndarray]:
        # fresh arrays on every call (render=False frames are one shared read-only array); joints stay in +-2.9 rad
        return {
            "agent": obs.agent_rgb.copy(),
            "wrist": obs.wrist_rgb.copy(),
            "q": np.clip(obs.q, -np.pi, np.pi),
            "u": np.array([obs.u], dtype=np.float64),
        }

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        episode_seed = seed if seed is not None else int(self.np_random.integers(2**31 - 1))
        self._last = self._env.reset(episode_seed)
        return self._to_dict(self._last), {"instruction": self._env.instruction, "seed": episode_seed}

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict]:
        self._last = self._env.step(np.asarray(action, dtype=np.float64))
        status = self._judge.stage_status()
        reward = float(np.mean(status)) if status else 0.0
        terminated = bool(status) and all(status)
        truncated = self._last.step >= self._env.step_budget
        info = {"stage_status": status} if self.stage_info else {}
        return self._to_dict(self._last), reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        if self.render_mode == "rgb_array" and self._last is not None:
            return self._last.agent_rgb
        return None

    def close(self) -> None:
        self._env.close()
