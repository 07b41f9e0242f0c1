"""Damped-least-squares inverse kinematics of the tabletop arm on a scratch `MjData`.

The IK runs on the *commanded* joint vector (not the measured one): each call starts from the previous command,
iterates a few DLS steps toward the target tool pose in a private `MjData`, and returns the next command. This
is the variant that tracks to millimetres here; stepping from the measured state lags by centimetres.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from harnesswam._optional import require
from harnesswam.envs.tabletop.scene import ARM_JOINTS, DOWN_QUAT, HOME_Q, JOINT_LIMITS


@dataclass(frozen=True)
class IKConfig:
    """Gains of the DLS solver."""

    damping: float = 0.05  # lambda of the damped pseudo-inverse
    iterations: int = 3  # DLS iterations per call
    null_gain: float = 0.05  # pull of the null-space toward HOME_Q per iteration
    rot_weight: float = 0.5  # weight of the orientation error against the position error (m per rad)


class ArmIK:
    """Joint targets that put the tool centre (site "tcp") at a world position, pointing straight down."""

    def __init__(self, model: Any, config: IKConfig = IKConfig()) -> None:
        self._mj = require("mujoco", "sim")
        self._model = model
        self._data = self._mj.MjData(model)
        self._cfg = config
        self._qadr = np.array([model.joint(j).qposadr[0] for j in ARM_JOINTS])
        self._dadr = np.array([model.joint(j).dofadr[0] for j in ARM_JOINTS])
        self._site = model.site("tcp").id
        self._lo = np.array([lo for lo, _ in JOINT_LIMITS]) + 1e-3
        self._hi = np.array([hi for _, hi in JOINT_LIMITS]) - 1e-3
        self._home = np.array(HOME_Q)
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))

    def forward(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tool-centre position and orientation quaternion at joint vector `q`."""
        self._data.qpos[self._qadr] = q
        self._mj.mj_kinematics(self._model, self._data)
        quat = np.zeros(4)
        self._mj.mju_mat2Quat(quat, self._data.site_xmat[self._site])
        return self._data.site_xpos[self._site].copy(), quat

    def solve(
        self,
        q_start: np.ndarray,
        target_pos: np.ndarray,
        target_quat: np.ndarray = np.array(DOWN_QUAT),
        iterations: int | None = None,
    ) -> np.ndarray:
        """A joint vector near `q_start` that moves the tool toward the target pose (a few DLS steps)."""
        mj, cfg = self._mj, self._cfg
        q = np.array(q_start, dtype=float)
        err = np.zeros(6)
        qerr, cur_conj, vel = np.zeros(4), np.zeros(4), np.zeros(3)
        for _ in range(iterations or cfg.iterations):
            pos, quat = self.forward(q)
            mj.mj_comPos(self._model, self._data)
            err[:3] = target_pos - pos
            mj.mju_negQuat(cur_conj, quat)
            mj.mju_mulQuat(qerr, target_quat, cur_conj)
            mj.mju_quat2Vel(vel, qerr, 1.0)
            err[3:] = cfg.rot_weight * vel
            mj.mj_jacSite(self._model, self._data, self._jacp, self._jacr, self._site)
            jac = np.vstack([self._jacp[:, self._dadr], cfg.rot_weight * self._jacr[:, self._dadr]])
            jjt = jac @ jac.T + cfg.damping**2 * np.eye(6)
            dq = jac.T @ np.linalg.solve(jjt, err)
            pinv = jac.T @ np.linalg.solve(jjt, np.eye(6))
            dq += (np.eye(len(q)) - pinv @ jac) @ (cfg.null_gain * (self._home - q))
            q = np.clip(q + dq, self._lo, self._hi)
        return q

    def error(self, q: np.ndarray, target_pos: np.ndarray) -> float:
        """Position error (m) of the tool at `q` from `target_pos`."""
        return float(np.linalg.norm(self.forward(q)[0] - target_pos))
