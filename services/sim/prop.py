"""The object of a toss or a pick, for the wrist camera to see: where it is, from the TCP and the gripper alone.

A diffusion policy sees its task's phase in the wrist view: the object ahead before the grasp, in the fingers
until the release, gone after. The demonstrations (umi_policy.sim_demos) and the simulator (umi_sim.service) move
the scene's prop body with these same rules, so a policy trained on the one sees the same thing in the other:

- resting where it was placed, until the fingers close on it: the gripper narrower than the object plus
  ``close_margin_m`` with the TCP within ``grasp_radius_m`` of it;
- held: it keeps the pose relative to the TCP it had at the grasp;
- released when the gripper opens wider than the object plus ``open_margin_m``: it flies from there with the
  TCP's velocity (the last two updates' difference) under gravity, until it lands on the floor (z = 0);
- landed: it stays.

No contact forces: the prop is a mocap body without collisions (robots/*/scene.xml), drawn only. The grasp is
the gripper's word for it, as a UMI gripper's width is in a demonstration; the robot feels no mass.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from umi_traj.rotations import quat_from_matrix, quat_to_matrix, se3_np

PROP_BODY = "prop"  # the scene's mocap body (and its one geom) that this moves
GRAVITY_MPS2 = 9.81  # MuJoCo's default, which the scenes keep (no <option gravity>)


class PropEvent(NamedTuple):
    name: str  # "grasped", "released", "landed"
    t_s: float
    speed_mps: float = 0.0


class Prop:
    RESTING, HELD, FLYING, LANDED = "resting", "held", "flying", "landed"

    def __init__(self, position_m, quat_wxyz=(1.0, 0.0, 0.0, 0.0), *, size_m: float = 0.04,
                 grasp_radius_m: float = 0.04, close_margin_m: float = 0.005, open_margin_m: float = 0.01):
        self.size_m = float(size_m)
        self.grasp_radius_m = float(grasp_radius_m)
        self.close_below_m = self.size_m + float(close_margin_m)
        self.open_above_m = self.size_m + float(open_margin_m)
        self.pos_m = np.asarray(position_m, dtype=float).copy()
        self.quat_wxyz = np.asarray(quat_wxyz, dtype=float).copy()
        if self.pos_m.shape != (3,) or self.quat_wxyz.shape != (4,) or not (
                np.isfinite(self.pos_m).all() and np.isfinite(self.quat_wxyz).all()):
            raise ValueError(f"a prop's place must be a finite position (3) and quaternion (4), got "
                             f"{position_m} / {quat_wxyz}")
        self.state = self.RESTING
        self._in_tcp: np.ndarray | None = None  # 4x4: the prop in the TCP frame while held
        self._last: tuple[float, np.ndarray] | None = None  # (t_s, TCP position) of the previous update
        self._flight: tuple[float, np.ndarray, np.ndarray, float] | None = None  # t0, p0, v0, landing time

    def update(self, t_s: float, tcp_pos_m, tcp_quat_wxyz, gripper_width_m: float) -> PropEvent | None:
        """Advance to ``t_s`` with the TCP and the gripper there; the event this update caused, if any."""
        tcp_pos_m = np.asarray(tcp_pos_m, dtype=float)
        last, self._last = self._last, (t_s, tcp_pos_m.copy())
        if self.state == self.RESTING:
            near = np.linalg.norm(tcp_pos_m - self.pos_m) <= self.grasp_radius_m
            if near and gripper_width_m <= self.close_below_m:
                tcp = _pose(tcp_pos_m, tcp_quat_wxyz)
                self._in_tcp = np.linalg.inv(tcp) @ _pose(self.pos_m, self.quat_wxyz)
                self.state = self.HELD
                return PropEvent("grasped", t_s)
        elif self.state == self.HELD:
            self._carry(tcp_pos_m, tcp_quat_wxyz)
            if gripper_width_m > self.open_above_m:
                v = (tcp_pos_m - last[1]) / (t_s - last[0]) if last is not None and t_s > last[0] else np.zeros(3)
                self._flight = (t_s, self.pos_m.copy(), v, t_s + _fall_s(self.pos_m[2] - self.size_m / 2, v[2]))
                self.state = self.FLYING
                return PropEvent("released", t_s, float(np.linalg.norm(v)))
        elif self.state == self.FLYING:
            t0, p0, v0, t_land = self._flight
            tau = min(t_s, t_land) - t0
            self.pos_m = p0 + v0 * tau + np.array([0.0, 0.0, -0.5 * GRAVITY_MPS2 * tau * tau])
            if t_s >= t_land:
                self.pos_m[2] = self.size_m / 2
                self.state = self.LANDED
                return PropEvent("landed", t_s)
        return None

    def _carry(self, tcp_pos_m: np.ndarray, tcp_quat_wxyz) -> None:
        held = _pose(tcp_pos_m, tcp_quat_wxyz) @ self._in_tcp
        self.pos_m = held[:3, 3].copy()
        self.quat_wxyz = quat_from_matrix(held[:3, :3])


def _pose(pos_m, quat_wxyz) -> np.ndarray:
    return se3_np(quat_to_matrix(np.asarray(quat_wxyz, dtype=float)), pos_m)


def _fall_s(height_m: float, vz_mps: float) -> float:
    """Time until a body ``height_m`` above the floor, rising at ``vz_mps``, reaches it under gravity."""
    height_m = max(0.0, height_m)
    return (vz_mps + math.sqrt(vz_mps * vz_mps + 2.0 * GRAVITY_MPS2 * height_m)) / GRAVITY_MPS2
