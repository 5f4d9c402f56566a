"""Joint commands into PD targets, and the PD law every executor runs at physics rate.

    tau = clip(kp (q* - q) + kd (dq* - dq), -tau_max, tau_max)

A JointCommand from the network is checked and clipped here before anything reaches the actuators: wrong joint
order or wrong sizes are refused (one sentence, counted by the caller); targets outside the joint ranges and gains
beyond the spec's limits are clipped (and counted); the bus has already dropped non-finite messages.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from umi_core import msgs
from umi_robots import RobotSpec

Mode = msgs.JointCommand.Mode


class CommandRejected(ValueError):
    """A JointCommand that cannot be executed; the message says why, in one sentence."""


@dataclass
class PdTargets:
    """Per-joint PD set-points (spec order); float64 arrays of n_joints."""

    q_rad: np.ndarray
    dq_radps: np.ndarray
    kp: np.ndarray
    kd: np.ndarray

    @classmethod
    def hold(cls, spec: RobotSpec, q_rad: np.ndarray | None = None) -> PdTargets:
        """Hold a pose (default: the spec's default pose) with the spec's gains."""
        q = spec.array("default_joint_pos_rad") if q_rad is None else q_rad
        return cls(q.copy(), np.zeros(spec.n_joints), spec.array("kp").copy(), spec.array("kd").copy())

    @classmethod
    def damping(cls, spec: RobotSpec) -> PdTargets:
        """kp = 0, the spec's damping kd: what a timed-out or stopped robot gets."""
        n = spec.n_joints
        return cls(np.zeros(n), np.zeros(n), np.zeros(n), spec.array("damping_kd").copy())

    def copy(self) -> PdTargets:
        return PdTargets(self.q_rad.copy(), self.dq_radps.copy(), self.kp.copy(), self.kd.copy())


class CommandChecker:
    """Turns JointCommands into PdTargets for one robot spec; counts what it had to clip."""

    def __init__(self, spec: RobotSpec):
        self.spec = spec
        rng = spec.array("joint_range_rad")
        self._q_lo, self._q_hi = rng[:, 0], rng[:, 1]
        self._kp_max = spec.array("kp") * spec.gain_limit_ratio
        self._kd_max = np.maximum(spec.array("kd"), spec.array("damping_kd")) * spec.gain_limit_ratio
        self._crc = spec.joint_order_crc32
        self.clipped_values = 0  # joint values clipped since start (targets and gains)

    def _array(self, values, name: str, default: np.ndarray | None) -> np.ndarray:
        n = self.spec.n_joints
        if len(values) == 0 and default is not None:
            return default.copy()
        if len(values) != n:
            raise CommandRejected(f"JointCommand.{name} has {len(values)} values; this robot has {n} joints")
        return np.asarray(values, dtype=np.float64)

    def targets(self, cmd: msgs.JointCommand) -> PdTargets:
        if cmd.joint_order_crc32 not in (0, self._crc):
            raise CommandRejected(
                f"JointCommand joint order CRC {cmd.joint_order_crc32:#010x} is not this robot's "
                f"({self._crc:#010x}): the sender uses another joint order or robot spec"
            )
        zeros = np.zeros(self.spec.n_joints)
        if cmd.mode == Mode.MODE_POSITION:
            q = self._array(cmd.position_rad, "position_rad", None)
            kp = self._array(cmd.kp, "kp", self.spec.array("kp"))
            kd = self._array(cmd.kd, "kd", self.spec.array("kd"))
        else:  # DAMPING, and UNSPECIFIED treated as DAMPING (the safe reading of an incomplete command)
            q = zeros.copy()
            kp = zeros.copy()
            kd = self._array(cmd.kd, "kd", self.spec.array("damping_kd"))
        dq = self._array(cmd.velocity_radps, "velocity_radps", zeros)
        out = PdTargets(
            np.clip(q, self._q_lo, self._q_hi),
            dq,
            np.clip(kp, 0.0, self._kp_max),
            np.clip(kd, 0.0, self._kd_max),
        )
        self.clipped_values += int(
            np.count_nonzero(out.q_rad != q) + np.count_nonzero(out.kp != kp) + np.count_nonzero(out.kd != kd)
        )
        return out


def pd_torque(q: np.ndarray, dq: np.ndarray, t: PdTargets, torque_limit_nm: np.ndarray,
              out: np.ndarray | None = None) -> np.ndarray:
    """The PD law with torque clipping (numpy; the Warp backend runs the same law as a kernel)."""
    tau = t.kp * (t.q_rad - q) + t.kd * (t.dq_radps - dq)
    return np.clip(tau, -torque_limit_nm, torque_limit_nm, out=out)
