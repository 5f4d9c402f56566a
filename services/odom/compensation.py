"""Latency compensation (any source; output SOURCE_PREDICTED): forward-integrate the last measured base pose from
its stamp to now with the base twist the robot itself measures.

- rotation: the IMU gyro (base frame);
- translation: leg kinematics. A stance foot's contact point does not move in the world, so in the base frame
  0 = v_base + omega x r_foot + J_foot(q) dq, i.e. v_base = -(J_foot(q) dq + omega x r_foot), averaged over the
  feet in contact. J_foot and r_foot come from MuJoCo on the robot's own model (robot spec), with the base fixed at
  the origin so that world = base frame.

Every joints/state becomes one (stamp, v_base, omega) sample in a fixed-size ring buffer (nothing is allocated per
message but the few temporaries numpy makes); a prediction integrates the samples (zero-order hold) over
[measurement stamp, now]. The official deployment did the same and found it "did not improve significantly";
``umi bench odom`` (bench.py) measures how much it does here.
"""

from __future__ import annotations

import math
import threading

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from umi_core import msgs
from umi_odom.geometry import quat_exp_f, quat_mul_f, quat_rotate_f

# Why a prediction was not made (metrics compensation_<reason>).
NO_JOINT_STATE = "no_joint_state"
JOINT_STATE_STALE = "joint_state_stale"
TOO_OLD = "measurement_too_old"
# Why a joints/state was not used.
BAD_LENGTH = "joint_state_bad_length"
WRONG_ORDER = "joint_state_wrong_order"
OUT_OF_ORDER = "joint_state_out_of_order"


class CompensationConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    enabled: bool = False
    robot_model: str = Field("go2_arx5", description="robot spec whose MJCF gives the leg kinematics")
    history_s: float = Field(1.0, gt=0.0, le=10.0, description="joint-state history kept (>= the largest latency)")
    max_horizon_s: float = Field(0.5, gt=0.0, description="older measurements are published as measured")
    max_joint_state_age_s: float = Field(0.05, gt=0.0, description="newest joints/state must be at most this old")
    joint_state_rate_hz: float = Field(200.0, gt=0.0, description="sizes the ring buffer")


class LegKinematics:
    """Base velocity from joint positions/velocities, gyro and foot contacts (base frame)."""

    def __init__(self, spec):
        import mujoco

        self._mj = mujoco
        self.spec = spec
        self.model = mujoco.MjModel.from_xml_path(str(spec.mjcf_path))
        self.data = mujoco.MjData(self.model)
        m = self.model
        base = m.body(spec.base_body)
        if base.jntnum[0] < 1 or m.jnt_type[base.jntadr[0]] != mujoco.mjtJoint.mjJNT_FREE:
            raise ValueError(f"robot {spec.name}: body {spec.base_body!r} has no free joint")
        self._free_qpos = int(m.jnt_qposadr[base.jntadr[0]])
        self._qpos_adr = np.array([m.joint(n).qposadr[0] for n in spec.joint_names])
        dofs = np.array([m.joint(n).dofadr[0] for n in spec.joint_names])
        # Joint dofs are one contiguous block in every model we have: a slice, not a fancy-index copy per foot.
        contiguous = bool(np.all(np.diff(dofs) == 1))
        self._dofs = slice(int(dofs[0]), int(dofs[-1]) + 1) if contiguous else dofs
        self._feet = [(m.geom(g).id, int(m.geom(g).bodyid[0]), float(m.geom(g).size[0])) for g in spec.foot_geoms]
        self._jacp = np.zeros((3, m.nv))
        self._point = np.zeros(3)
        self._v_rel = np.zeros(3)
        self._sum = np.zeros(3)
        self.data.qpos[self._free_qpos:self._free_qpos + 7] = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)

    @property
    def n_feet(self) -> int:
        return len(self._feet)

    def base_velocity(self, q_rad: np.ndarray, dq_radps: np.ndarray, gyro_radps: np.ndarray,
                      contact: np.ndarray, up_in_base: np.ndarray, out_mps: np.ndarray) -> int:
        """Writes v_base (base frame) into out_mps; returns the number of stance feet used (0: out untouched)."""
        n_stance = int(np.count_nonzero(contact))
        if n_stance == 0:
            return 0
        mj, m, d = self._mj, self.model, self.data
        d.qpos[self._qpos_adr] = q_rad
        mj.mj_kinematics(m, d)
        mj.mj_comPos(m, d)  # mj_jac needs the com-based motion dofs
        total = self._sum
        total[:] = 0.0
        wx, wy, wz = gyro_radps
        for i, (geom, body, radius) in enumerate(self._feet):
            if not contact[i]:
                continue
            # The contact point: the bottom of the foot sphere along gravity (the sphere rolls; its centre moves).
            np.multiply(up_in_base, -radius, out=self._point)
            self._point += d.geom_xpos[geom]
            mj.mj_jac(m, d, self._jacp, None, self._point, body)
            np.dot(self._jacp[:, self._dofs], dq_radps, out=self._v_rel)
            rx, ry, rz = self._point
            total[0] -= self._v_rel[0] + (wy * rz - wz * ry)
            total[1] -= self._v_rel[1] + (wz * rx - wx * rz)
            total[2] -= self._v_rel[2] + (wx * ry - wy * rx)
        np.divide(total, n_stance, out=out_mps)
        return n_stance


class Compensator:
    """Ring buffer of measured base twists + forward integration of a delayed pose. Thread-safe."""

    def __init__(self, spec, cfg: CompensationConfig):
        self.cfg = cfg
        self.spec = spec
        self.legs = LegKinematics(spec)
        self.n_joints = spec.n_joints
        self._crc = spec.joint_order_crc32
        capacity = int(math.ceil(cfg.history_s * cfg.joint_state_rate_hz * 1.5)) + 8
        self._t_ns = np.zeros(capacity, dtype=np.int64)
        self._v = np.zeros((capacity, 3))
        self._w = np.zeros((capacity, 3))
        self._n = 0  # samples written so far; slot of sample k is k % capacity
        self._q = np.zeros(self.n_joints)
        self._dq = np.zeros(self.n_joints)
        self._gyro = np.zeros(3)
        self._up = np.array([0.0, 0.0, 1.0])
        self._contact = np.zeros(self.legs.n_feet, dtype=bool)
        self._v_last = np.zeros(3)  # held through flight phases (no foot in contact)
        self._lock = threading.Lock()
        self.counts = dict.fromkeys((NO_JOINT_STATE, JOINT_STATE_STALE, TOO_OLD, BAD_LENGTH, WRONG_ORDER,
                                     OUT_OF_ORDER), 0)
        self.joint_states = 0
        self.predictions = 0
        self.flight_samples = 0
        self.partial = 0  # predictions whose measurement is older than the history (integrated from its start)

    # --- input --------------------------------------------------------------------------------------------------
    def on_joint_state(self, msg: msgs.JointState) -> bool:
        """One joints/state -> one twist sample. False (counted) if its layout is not the robot spec's."""
        if msg.joint_order_crc32 and msg.joint_order_crc32 != self._crc:
            self.counts[WRONG_ORDER] += 1
            return False
        n = self.n_joints
        if len(msg.position_rad) != n or len(msg.velocity_radps) != n or len(msg.foot_contact) != self.legs.n_feet:
            self.counts[BAD_LENGTH] += 1
            return False
        with self._lock:  # the scratch arrays are shared: one joint state at a time
            self._q[:] = msg.position_rad
            self._dq[:] = msg.velocity_radps
            self._contact[:] = msg.foot_contact
            g = msg.imu.angular_velocity_radps
            self._gyro[0], self._gyro[1], self._gyro[2] = g.x, g.y, g.z
            o = msg.imu.orientation
            if o.w or o.x or o.y or o.z:
                # World up in the base frame = the last row of R(q_imu).
                w, x, y, z = o.w, o.x, o.y, o.z
                s = 1.0 / (w * w + x * x + y * y + z * z)
                self._up[0], self._up[1], self._up[2] = (2 * s * (x * z - w * y), 2 * s * (y * z + w * x),
                                                         1 - 2 * s * (x * x + y * y))
            return self._add_sample(msg.header.stamp_ns, self._q, self._dq, self._gyro, self._contact, self._up)

    def add_sample(self, stamp_ns: int, q_rad, dq_radps, gyro_radps, contact, up_in_base) -> bool:
        """One twist sample from arrays (False, counted, if not newer than the last one)."""
        with self._lock:
            return self._add_sample(stamp_ns, q_rad, dq_radps, gyro_radps, contact, up_in_base)

    def _add_sample(self, stamp_ns: int, q_rad, dq_radps, gyro_radps, contact, up_in_base) -> bool:
        # Caller holds the lock.
        if self._n and stamp_ns <= self._t_ns[(self._n - 1) % len(self._t_ns)]:
            self.counts[OUT_OF_ORDER] += 1  # reordered or duplicated: the buffer stays sorted
            return False
        slot = self._n % len(self._t_ns)
        v = self._v[slot]
        if self.legs.base_velocity(q_rad, dq_radps, gyro_radps, contact, up_in_base, v) == 0:
            v[:] = self._v_last
            self.flight_samples += 1
        else:
            self._v_last[:] = v
        self._w[slot] = gyro_radps
        self._t_ns[slot] = stamp_ns
        self._n += 1
        self.joint_states += 1
        return True

    def latest_twist(self) -> tuple[np.ndarray, np.ndarray] | None:
        with self._lock:
            if not self._n:
                return None
            slot = (self._n - 1) % len(self._t_ns)
            return self._v[slot].copy(), self._w[slot].copy()

    def newest_stamp_ns(self) -> int | None:
        with self._lock:
            return int(self._t_ns[(self._n - 1) % len(self._t_ns)]) if self._n else None

    # --- output -------------------------------------------------------------------------------------------------
    def predict(self, stamp_ns: int, position_m, orientation_wxyz, now_ns: int):
        """(position_m, orientation_wxyz) at now_ns, or (None, reason) if it cannot be predicted."""
        cfg = self.cfg
        with self._lock:
            n = self._n
            if n == 0:
                self.counts[NO_JOINT_STATE] += 1
                return None, NO_JOINT_STATE
            cap = len(self._t_ns)
            t_ns, v_all, w_all = self._t_ns, self._v, self._w
            newest = n - 1
            if now_ns - t_ns[newest % cap] > cfg.max_joint_state_age_s * 1e9:
                self.counts[JOINT_STATE_STALE] += 1
                return None, JOINT_STATE_STALE
            if now_ns - stamp_ns > cfg.max_horizon_s * 1e9:
                self.counts[TOO_OLD] += 1
                return None, TOO_OLD
            oldest = max(0, n - cap)
            # The sample in effect at the measurement's stamp: the newest one at or before it.
            k = newest
            while k > oldest and t_ns[k % cap] > stamp_ns:
                k -= 1
            if t_ns[k % cap] > stamp_ns:
                self.partial += 1
            px, py, pz = (float(c) for c in position_m)
            q = tuple(float(c) for c in orientation_wxyz)
            t = stamp_ns
            while t < now_ns:
                seg_end = min(t_ns[(k + 1) % cap].item(), now_ns) if k < newest else now_ns
                dt_s = (seg_end - t) * 1e-9
                if dt_s > 0.0:
                    slot = k % cap
                    wx, wy, wz = w_all[slot].tolist()  # plain floats: numpy scalars cost more than they save here
                    vx, vy, vz = v_all[slot].tolist()
                    # Midpoint rule: the body-frame velocity is rotated by the attitude halfway through the step;
                    # two half-step rotations about the same axis make the full step.
                    half = quat_exp_f(wx, wy, wz, 0.5 * dt_s)
                    q_mid = quat_mul_f(q, half)
                    dx, dy, dz = quat_rotate_f(q_mid, vx, vy, vz)
                    px += dx * dt_s
                    py += dy * dt_s
                    pz += dz * dt_s
                    q = quat_mul_f(q_mid, half)
                t = seg_end
                k += 1
            norm = math.sqrt(sum(c * c for c in q))
            self.predictions += 1
            return (np.array([px, py, pz]), np.array(q) / norm), None

    def metrics(self) -> dict[str, float]:
        out = {f"compensation_{r}": c for r, c in self.counts.items()}
        out.update(compensation_predictions=self.predictions, compensation_joint_states=self.joint_states,
                   compensation_flight_samples=self.flight_samples, compensation_partial=self.partial)
        return out
