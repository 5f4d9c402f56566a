"""Whether the arm alone reaches a TCP pose with the trunk held still: inverse kinematics on the robot's MJCF.

Levenberg-Marquardt on the arm's joints (a step is kept only when it lowers the error; the damping adapts),
clipped to the joint ranges, started from the arm configurations of a seeded table whose poses lie nearest to
the target (random starts alone missed one reachable pose in ten); the best start's pose error is the answer.
Position and orientation share one residual, the orientation's rotation vector weighted by
``ORN_WEIGHT_M_PER_RAD`` (1 rad counts as 10 cm), so an unreachable pose comes back as the closest compromise.
Used to check that generated trajectories stay where the arm can be (tools/reach_check.py, the trajectory
tests); a whole-body controller can lean and step beyond this, at a cost.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from umi_robots.spec import RobotSpec

ORN_WEIGHT_M_PER_RAD = 0.1
# A pose counts as reached within these (tools/reach_check.py's "reached" column).
REACHED_POS_M, REACHED_ORN_RAD = 0.01, np.deg2rad(3.0)


@dataclass(frozen=True)
class Reach:
    pos_err_m: float
    orn_err_rad: float
    q_rad: np.ndarray  # the arm's joints of the best solution, in the order given to ArmReach

    @property
    def reached(self) -> bool:
        return self.pos_err_m < REACHED_POS_M and self.orn_err_rad < REACHED_ORN_RAD


class ArmReach:
    def __init__(self, spec: RobotSpec, arm_joints: Sequence[str], trunk_pos_m: Sequence[float],
                 trunk_quat_wxyz: Sequence[float] = (1.0, 0.0, 0.0, 0.0), *, starts: int = 8,
                 iterations: int = 300, table_size: int = 4000, seed: int = 0):
        self.model = mujoco.MjModel.from_xml_path(str(spec.mjcf_path))
        self.data = mujoco.MjData(self.model)
        self.site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, spec.tcp_site)
        joints = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, name) for name in arm_joints]
        self.qpos_adr, self.dof_adr = self.model.jnt_qposadr[joints], self.model.jnt_dofadr[joints]
        self.lo, self.hi = self.model.jnt_range[joints, 0], self.model.jnt_range[joints, 1]
        self.data.qpos[0:3], self.data.qpos[3:7] = trunk_pos_m, trunk_quat_wxyz
        self.starts, self.iterations = starts, iterations
        self._jp, self._jr = np.zeros((3, self.model.nv)), np.zeros((3, self.model.nv))
        self._table_q = np.random.default_rng(seed).uniform(self.lo, self.hi, size=(table_size, len(joints)))
        poses = [self.tcp_pose(q) for q in self._table_q]
        self._table_pos = np.array([pos for pos, _ in poses])
        self._table_rot = np.array([rot for _, rot in poses])

    def tcp_pose(self, q_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(position m, rotation matrix) of the TCP with the arm at q_rad."""
        self.data.qpos[self.qpos_adr] = q_rad
        mujoco.mj_kinematics(self.model, self.data)
        return self.data.site_xpos[self.site].copy(), self.data.site_xmat[self.site].reshape(3, 3).copy()

    def random_reachable_pose(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(position m, quaternion wxyz) of the TCP at a random arm configuration: reachable by construction."""
        pos, rot = self.tcp_pose(rng.uniform(self.lo, self.hi))
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, rot.reshape(-1))
        return pos, quat

    def _residual(self, q_rad: np.ndarray, pos_m: np.ndarray, rot: np.ndarray) -> np.ndarray:
        p, r = self.tcp_pose(q_rad)
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, (rot @ r.T).reshape(-1))
        rotvec = np.zeros(3)
        mujoco.mju_quat2Vel(rotvec, quat, 1.0)
        return np.concatenate([pos_m - p, ORN_WEIGHT_M_PER_RAD * rotvec])

    def _descend(self, q: np.ndarray, pos_m: np.ndarray, rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        e, damping, data_at_q = self._residual(q, pos_m, rot), 1e-2, True
        for _ in range(self.iterations):
            if e @ e < 1e-10:  # 10 µm: done
                break
            if not data_at_q:  # a rejected step left the kinematics at its trial point
                self.tcp_pose(q)
            mujoco.mj_comPos(self.model, self.data)
            mujoco.mj_jacSite(self.model, self.data, self._jp, self._jr, self.site)
            jac = np.vstack([self._jp[:, self.dof_adr], ORN_WEIGHT_M_PER_RAD * self._jr[:, self.dof_adr]])
            step = np.linalg.solve(jac.T @ jac + damping * np.eye(len(q)), jac.T @ e)
            trial = np.clip(q + step, self.lo, self.hi)
            e_trial = self._residual(trial, pos_m, rot)
            data_at_q = e_trial @ e_trial < e @ e
            if data_at_q:
                q, e, damping = trial, e_trial, max(damping / 3.0, 1e-6)
            else:
                damping = min(damping * 5.0, 1e3)
        return q, e

    def solve(self, pos_m: Sequence[float], quat_wxyz: Sequence[float]) -> Reach:
        """The arm's closest approach to the pose (trunk still), from ``starts`` seeded random starts."""
        pos_m, rot = np.asarray(pos_m, dtype=float), np.zeros(9)
        mujoco.mju_quat2Mat(rot, np.asarray(quat_wxyz, dtype=float))
        rot = rot.reshape(3, 3)
        # Nearest table entries by the residual's own metric: distance + weight x rotation angle.
        cos = (np.einsum("nij,ij->n", self._table_rot, rot) - 1.0) / 2.0
        cost = (np.linalg.norm(self._table_pos - pos_m, axis=1)
                + ORN_WEIGHT_M_PER_RAD * np.arccos(np.clip(cos, -1.0, 1.0)))
        best_q, best_e = None, None
        for i in np.argsort(cost)[: self.starts]:
            q, e = self._descend(self._table_q[i].copy(), pos_m, rot)
            if best_e is None or e @ e < best_e @ best_e:
                best_q, best_e = q, e
            if best_e @ best_e < 1e-10:
                break
        p, r = self.tcp_pose(best_q)
        cos = np.clip((np.trace(r.T @ rot) - 1.0) / 2.0, -1.0, 1.0)
        return Reach(float(np.linalg.norm(pos_m - p)), float(np.arccos(cos)), best_q)
