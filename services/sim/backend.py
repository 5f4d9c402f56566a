"""Simulator backends: the robot's physics behind one interface, on MuJoCo (CPU, one robot) or MuJoCo Warp (many).

Every physics step is: PD torque from the current state -> ``step2`` (dynamics, integration) -> ``step1`` (positions,
velocities and their sensors of the new state). So between steps everything read is consistent with qpos/qvel;
acceleration-stage sensors (accelerometer, foot touch, contacts) and the reported torque belong to the step that
led to the state, as on a real robot, whose measurements come from its last control cycle.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import mujoco
import numpy as np

from umi_core import msgs
from umi_sim.model import FOOT_CONTACT_THRESHOLD_N, FREE_QPOS, FREE_QVEL, RobotModel
from umi_sim.pd import PdTargets, pd_torque


@dataclass
class RobotState:
    """One robot's simulated state (spec joint order; world = the simulator's frame, z up)."""

    sim_time_s: float
    q_rad: np.ndarray
    dq_radps: np.ndarray
    tau_nm: np.ndarray
    imu_quat_wxyz: np.ndarray
    imu_gyro_radps: np.ndarray
    imu_acc_mps2: np.ndarray
    foot_force_n: np.ndarray
    base_pos_m: np.ndarray
    base_quat_wxyz: np.ndarray
    base_lin_vel_world_mps: np.ndarray
    base_ang_vel_body_radps: np.ndarray
    tcp_pos_m: np.ndarray
    tcp_quat_wxyz: np.ndarray
    non_foot_contacts: list[str]

    @property
    def foot_contact(self) -> np.ndarray:
        return self.foot_force_n > FOOT_CONTACT_THRESHOLD_N

    @property
    def base_lin_vel_body_mps(self) -> np.ndarray:
        rot = np.empty(9)
        mujoco.mju_quat2Mat(rot, self.base_quat_wxyz)
        return rot.reshape(3, 3).T @ self.base_lin_vel_world_mps


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.empty(4)
    mujoco.mju_mulQuat(out, a, b)
    return out


def _yaw_quat(yaw_rad: float) -> np.ndarray:
    return np.array([np.cos(yaw_rad / 2), 0.0, 0.0, np.sin(yaw_rad / 2)])


# Long enough that the PD stand from the home keyframe has all but stopped creeping (the TCP ~1 mm per second
# then, less after; `Backend.settle`): the simulator service's default and the simulated demonstrations' stance.
SETTLE_S = 15.0


class Backend(ABC):
    """n_robots robots, each in its own world, stepped together."""

    name: str

    def __init__(self, model: RobotModel, n_robots: int):
        if n_robots < 1:
            raise ValueError(f"n_robots must be at least 1, got {n_robots}")
        self.model = model
        self.spec = model.spec
        self.n_robots = n_robots
        self.dt_s = model.dt_s
        self.step_count = 0
        self._torque_limit = self.spec.array("torque_limit_nm")
        self._payload_kg = np.zeros(n_robots)

    # --- what each backend implements ----------------------------------------------------------------------------
    @abstractmethod
    def reset(self) -> None:
        """Every robot back to the home keyframe, targets = hold the default pose."""

    @abstractmethod
    def set_targets(self, robot: int, targets: PdTargets) -> None: ...

    @abstractmethod
    def step(self, n_steps: int = 1) -> None:
        """Advance all robots by n physics steps, PD at every step."""

    @abstractmethod
    def _host_rows(self, robot: int) -> dict[str, np.ndarray]:
        """qpos, qvel, ctrl, sensordata, site_xpos, site_xmat, time of one robot, as float64 host arrays."""

    @abstractmethod
    def _write_qpos_qvel(self, robot: int, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Overwrite one robot's state and recompute its positions (step1)."""

    @abstractmethod
    def _set_body_mass(self, robot: int, body_id: int, mass_kg: float) -> None: ...

    @abstractmethod
    def _set_sliding_friction(self, robot: int, geom_ids: np.ndarray, sliding: float) -> None: ...

    @abstractmethod
    def _restart_clock(self) -> None:
        """Every robot's simulated time back to 0 (its state as it is)."""

    # --- shared -------------------------------------------------------------------------------------------------
    def settle(self, seconds: float = SETTLE_S) -> None:
        """Stand every robot under the default pose's PD for ``seconds`` of physics, then start the clock again at
        0 with the robots as they stand: from the home keyframe the PD stand creeps for ~12 s (the base 1.9 cm
        lower, the TCP 4.3 cm ahead and 4.4 cm lower at 15 s than at 1 s; docs/sim.md, "Start-up"), so a robot that
        starts there stands where it will go on standing only after that."""
        if seconds > 0:
            self.step(round(seconds / self.dt_s))
            self._restart_clock()
            self.step_count = 0

    def sim_time_s(self, robot: int = 0) -> float:
        return float(self._host_rows(robot)["time"])

    def qpos(self, robot: int = 0) -> np.ndarray:
        return self._host_rows(robot)["qpos"]

    def state(self, robot: int = 0) -> RobotState:
        r = self._host_rows(robot)
        m = self.model
        qpos, qvel, sd = r["qpos"], r["qvel"], r["sensordata"]
        tcp_quat = np.empty(4)
        mujoco.mju_mat2Quat(tcp_quat, r["site_xmat"][m.tcp_site_id].reshape(9))
        return RobotState(
            sim_time_s=float(r["time"]),
            q_rad=qpos[FREE_QPOS:].copy(),
            dq_radps=qvel[FREE_QVEL:].copy(),
            tau_nm=r["ctrl"].copy(),
            imu_quat_wxyz=m.imu_quat.of(sd).copy(),
            imu_gyro_radps=m.imu_gyro.of(sd).copy(),
            imu_acc_mps2=m.imu_acc.of(sd).copy(),
            foot_force_n=sd[m.foot_touch_adr].copy(),
            base_pos_m=qpos[0:3].copy(),
            base_quat_wxyz=qpos[3:7].copy(),
            base_lin_vel_world_mps=qvel[0:3].copy(),
            base_ang_vel_body_radps=qvel[3:6].copy(),
            tcp_pos_m=r["site_xpos"][m.tcp_site_id].copy(),
            tcp_quat_wxyz=tcp_quat,
            non_foot_contacts=m.non_foot_contacts(sd),
        )

    def perturb(self, robot: int, p: msgs.SimPerturbation) -> None:
        """Apply a SimPerturbation to one robot (ValueError with one sentence if it cannot be applied)."""
        kind = p.WhichOneof("kind")
        if kind is None:
            raise ValueError("the SimPerturbation names no perturbation (push, payload, friction or teleport)")
        r = self._host_rows(robot)
        qpos, qvel = r["qpos"].copy(), r["qvel"].copy()
        if kind == "push":
            qvel[0:3] += [p.push.linear_mps.x, p.push.linear_mps.y, p.push.linear_mps.z]
            # The free joint's angular velocity is in the body frame; the push is given in the world frame.
            rot = np.empty(9)
            mujoco.mju_quat2Mat(rot, qpos[3:7])
            w_world = np.array([p.push.angular_radps.x, p.push.angular_radps.y, p.push.angular_radps.z])
            qvel[3:6] += rot.reshape(3, 3).T @ w_world
            self._write_qpos_qvel(robot, qpos, qvel)
        elif kind == "teleport":
            yaw = _yaw_quat(p.teleport.yaw_rad)
            qpos[0:3] += [p.teleport.offset_m.x, p.teleport.offset_m.y, p.teleport.offset_m.z]
            qpos[3:7] = _quat_mul(yaw, qpos[3:7])
            rot = np.empty(9)
            mujoco.mju_quat2Mat(rot, yaw)
            qvel[0:3] = rot.reshape(3, 3) @ qvel[0:3]  # world-frame velocity turns with the robot
            self._write_qpos_qvel(robot, qpos, qvel)
        elif kind == "payload":
            if not 0.0 <= p.payload.mass_kg <= 5.0:
                raise ValueError(f"payload mass {p.payload.mass_kg} kg is outside 0-5 kg (the ARX5 lifts ~1.5 kg)")
            self._set_body_mass(robot, self.model.payload_body_id, p.payload.mass_kg)
            self._payload_kg[robot] = p.payload.mass_kg
        elif kind == "friction":
            if not 0.05 <= p.friction.sliding <= 10.0:
                raise ValueError(f"sliding friction {p.friction.sliding} is outside 0.05-10 (training used 0.1-8)")
            geoms = np.append(self.model.foot_geom_ids, self.model.floor_geom_id)
            self._set_sliding_friction(robot, geoms, p.friction.sliding)


class MujocoBackend(Backend):
    """Plain MuJoCo on the CPU: one robot, ~0.1 ms per physics step, real time with a wide margin."""

    name = "mujoco"

    def __init__(self, model: RobotModel, n_robots: int = 1):
        if n_robots != 1:
            raise ValueError("the mujoco backend simulates one robot; use backend 'warp' for several")
        super().__init__(model, n_robots)
        self.mj = model.mj
        self.data = mujoco.MjData(self.mj)
        self._targets = PdTargets.hold(self.spec)
        self._q = self.data.qpos[FREE_QPOS:]  # views: no allocation per step
        self._dq = self.data.qvel[FREE_QVEL:]
        self.reset()

    def reset(self) -> None:
        mujoco.mj_resetDataKeyframe(self.mj, self.data, self.mj.key(self.spec.home_keyframe).id)
        mujoco.mj_forward(self.mj, self.data)
        self._targets = PdTargets.hold(self.spec)
        self.step_count = 0

    def set_targets(self, robot: int, targets: PdTargets) -> None:
        self._targets = targets

    def step(self, n_steps: int = 1) -> None:
        m, d = self.mj, self.data
        for _ in range(n_steps):
            pd_torque(self._q, self._dq, self._targets, self._torque_limit, out=d.ctrl)
            mujoco.mj_step2(m, d)
            mujoco.mj_step1(m, d)
        self.step_count += n_steps

    def _host_rows(self, robot: int) -> dict[str, np.ndarray]:
        d = self.data
        return {"qpos": d.qpos, "qvel": d.qvel, "ctrl": d.ctrl, "sensordata": d.sensordata,
                "site_xpos": d.site_xpos, "site_xmat": d.site_xmat, "time": np.float64(d.time)}

    def _write_qpos_qvel(self, robot: int, qpos: np.ndarray, qvel: np.ndarray) -> None:
        self.data.qpos[:] = qpos
        self.data.qvel[:] = qvel
        mujoco.mj_step1(self.mj, self.data)

    def _restart_clock(self) -> None:
        self.data.time = 0.0

    def _set_body_mass(self, robot: int, body_id: int, mass_kg: float) -> None:
        self.mj.body_mass[body_id] = mass_kg

    def _set_sliding_friction(self, robot: int, geom_ids: np.ndarray, sliding: float) -> None:
        self.mj.geom_friction[geom_ids, 0] = sliding


def make_backend(name: str, model: RobotModel, n_robots: int = 1, device: str | None = None) -> Backend:
    if name == "mujoco":
        return MujocoBackend(model, n_robots)
    if name == "warp":
        from umi_sim.backend_warp import WarpBackend  # warp and mujoco-warp load only when asked for

        return WarpBackend(model, n_robots, device=device)
    raise ValueError(f"unknown simulator backend {name!r}: use 'mujoco' (CPU, one robot) or 'warp' (MuJoCo Warp)")
