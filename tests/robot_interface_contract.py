"""The contract of the robot interface: what every implementation behind joints/state + joints/command must do.

The simulator passes it (tests/test_sim_contract.py); the robot gateway will run the same suite against its Go2
emulator. A test module subclasses ``RobotInterfaceContract`` and provides a class-scoped ``iface`` fixture (a
running implementation and a bus to reach it). Tests run in definition order on one running robot: the ones that
command it come after the ones that watch it stand, and the command timeout (which leaves it limp) comes last.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from helpers import wait_for

from umi_core import msgs
from umi_core.bus import Bus
from umi_robots import RobotSpec

Mode = msgs.JointCommand.Mode


@dataclass
class RobotInterface:
    """A running implementation of the robot interface, as the contract sees it."""

    bus: Bus  # joined to the implementation's network, robot id set
    spec: RobotSpec
    service: str  # its service name (status on svc/<service>/status)
    state_rate_hz: float = 200.0
    camera_rate_hz: float = 0.0
    command_timeout_s: float = 0.25
    statuses: list[msgs.ServiceStatus] = field(default_factory=list)

    def latest_status(self, after: int = 0, timeout_s: float = 5.0) -> msgs.ServiceStatus:
        wait_for(lambda: len(self.statuses) > after, timeout_s, what=f"a status of {self.service}")
        return self.statuses[-1]


class CommandStream:
    """Publishes ``make(t_s)`` on joints/command at 50 Hz from a thread, like a whole-body controller."""

    def __init__(self, bus: Bus, make: Callable[[float], msgs.JointCommand], rate_hz: float = 50.0):
        self._pub = bus.publisher("joints/command")
        self._make, self._period_s = make, 1.0 / rate_hz
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        t0 = time.monotonic()
        while not self._stop.wait(self._period_s):
            self._pub.publish(self._make(time.monotonic() - t0))

    def __enter__(self) -> CommandStream:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self._pub.close()


def position_command(spec: RobotSpec, q_rad: np.ndarray, kp=None, kd=None) -> msgs.JointCommand:
    cmd = msgs.JointCommand(mode=Mode.MODE_POSITION, joint_order_crc32=spec.joint_order_crc32)
    cmd.position_rad.extend(np.asarray(q_rad, dtype=float).tolist())
    cmd.kp.extend(spec.kp if kp is None else kp)
    cmd.kd.extend(spec.kd if kd is None else kd)
    return cmd


def collect(bus: Bus, stream: str, seconds: float) -> list:
    got: list = []
    sub = bus.subscriber(stream, callback=got.append)
    time.sleep(seconds)
    sub.close()
    return got


class RobotInterfaceContract:
    """Subclass in a test_*.py module and give it an ``iface`` fixture (class scope)."""

    def test_streams_arrive_at_their_rates(self, iface: RobotInterface):
        window_s = 3.0
        states = collect(iface.bus, "joints/state", window_s)
        assert states, "no joints/state"
        stamps_s = np.array([m.header.stamp_ns for m in states]) / 1e9
        rate_hz = (len(stamps_s) - 1) / (stamps_s[-1] - stamps_s[0])
        assert abs(rate_hz - iface.state_rate_hz) < 0.1 * iface.state_rate_hz, f"joints/state at {rate_hz:.1f} Hz"
        if iface.camera_rate_hz:
            images = collect(iface.bus, "camera/wrist", window_s)
            assert len(images) >= 2, "no camera/wrist"
            stamps_s = np.array([m.header.stamp_ns for m in images]) / 1e9
            rate_hz = (len(stamps_s) - 1) / (stamps_s[-1] - stamps_s[0])
            assert abs(rate_hz - iface.camera_rate_hz) < 0.1 * iface.camera_rate_hz, f"camera at {rate_hz:.1f} Hz"

    def test_joint_state_units_order_and_finiteness(self, iface: RobotInterface):
        spec = iface.spec
        states = collect(iface.bus, "joints/state", 0.5)
        assert states
        rng = spec.array("joint_range_rad")
        limit = spec.array("torque_limit_nm")
        for m in states:
            assert m.joint_order_crc32 == spec.joint_order_crc32
            for name in ("position_rad", "velocity_radps", "effort_nm"):
                values = np.array(getattr(m, name))
                assert values.shape == (spec.n_joints,), name
                assert np.isfinite(values).all(), name
            q = np.array(m.position_rad)
            assert ((q >= rng[:, 0] - 0.05) & (q <= rng[:, 1] + 0.05)).all(), "a joint outside its range (rad?)"
            assert (np.abs(np.array(m.effort_nm)) <= limit + 1e-6).all(), "effort above the torque limit"
            quat = m.imu.orientation
            assert math.isclose(quat.w ** 2 + quat.x ** 2 + quat.y ** 2 + quat.z ** 2, 1.0, abs_tol=1e-3)
            acc = m.imu.linear_acceleration_mps2
            # Standing: the accelerometer reads gravity in m/s^2 (not g, not mm/s^2).
            assert 8.0 < math.sqrt(acc.x ** 2 + acc.y ** 2 + acc.z ** 2) < 11.5
            assert len(m.foot_contact) == 4
            assert 0.0 <= m.gripper_width_m <= spec.gripper_width_range_m[1]
        last = states[-1]
        assert all(last.foot_contact), "standing, all four feet touch"
        if last.foot_force_n:
            # The feet carry the robot's weight (N, not kgf): within 25 % of m g.
            weight_n = spec.total_mass_kg * 9.81
            assert abs(sum(last.foot_force_n) - weight_n) < 0.25 * weight_n

    def test_commanded_joint_moves_in_the_spec_order(self, iface: RobotInterface):
        spec = iface.spec
        joint = spec.joint_names.index("joint1")  # the arm's base yaw: free to move without toppling the robot
        q0 = spec.array("default_joint_pos_rad")
        target = q0.copy()
        target[joint] += 0.5
        state = iface.bus.subscriber("joints/state")
        before = np.array(wait_for(lambda: state.latest, 5.0, what="joints/state").position_rad)
        with CommandStream(iface.bus, lambda _t: position_command(spec, target)):
            final = wait_for(lambda: (m := state.latest) is not None
                             and abs(m.position_rad[joint] - target[joint]) < 0.05 and m, 5.0,
                             what=f"{spec.joint_names[joint]} reaching its target")
        moved = np.abs(np.array(final.position_rad) - before)
        others = np.delete(moved, joint)
        # The legs sag a little more or less as the arm's weight moves; a swapped joint would move by ~0.5 rad.
        assert others.max() < 0.15, f"joints other than {spec.joint_names[joint]} moved: {others.round(3)}"
        state.close()

    def test_command_of_another_joint_order_is_refused(self, iface: RobotInterface):
        spec = iface.spec
        before = iface.latest_status().metrics.get("commands_rejected", 0)
        cmd = position_command(spec, spec.array("default_joint_pos_rad"))
        cmd.joint_order_crc32 = spec.joint_order_crc32 ^ 0xFFFF
        short = position_command(spec, spec.array("default_joint_pos_rad")[:12])
        pub = iface.bus.publisher("joints/command")
        for _ in range(5):
            pub.publish(cmd)
            pub.publish(short)
            time.sleep(0.02)
        pub.close()
        n = len(iface.statuses)
        wait_for(lambda: iface.latest_status(n).metrics.get("commands_rejected", 0) >= before + 10, 5.0,
                 what="the refused commands counted")

    def test_far_out_of_limit_command_is_clipped_never_applied_raw(self, iface: RobotInterface):
        spec = iface.spec
        before = iface.latest_status().metrics.get("command_values_clipped", 0)
        wild = np.full(spec.n_joints, 100.0)
        wild[::2] = -100.0
        states = []
        sub = iface.bus.subscriber("joints/state", callback=states.append)
        with CommandStream(iface.bus, lambda _t: position_command(spec, wild, kp=[1e6] * spec.n_joints,
                                                                  kd=[1e4] * spec.n_joints)):
            time.sleep(1.0)
        # Back to a sane pose so the tests after this one find a standing robot.
        with CommandStream(iface.bus, lambda _t: position_command(spec, spec.array("default_joint_pos_rad"))):
            time.sleep(1.5)
        sub.close()
        rng, limit = spec.array("joint_range_rad"), spec.array("torque_limit_nm")
        for m in states:
            assert (np.abs(np.array(m.effort_nm)) <= limit + 1e-6).all(), "torque above its limit reached a joint"
            q = np.array(m.position_rad)
            assert ((q >= rng[:, 0] - 0.1) & (q <= rng[:, 1] + 0.1)).all(), "a joint was driven out of its range"
        n = len(iface.statuses)
        wait_for(lambda: iface.latest_status(n).metrics.get("command_values_clipped", 0) > before, 5.0,
                 what="clipped values counted")

    def test_command_timeout_switches_to_damping(self, iface: RobotInterface):
        """Last: leaves the robot limp."""
        spec = iface.spec
        with CommandStream(iface.bus, lambda _t: position_command(spec, spec.array("default_joint_pos_rad"))):
            time.sleep(0.5)
        time.sleep(iface.command_timeout_s + 0.3)
        states = collect(iface.bus, "joints/state", 0.5)
        assert states
        damping_kd, limit = spec.array("damping_kd"), spec.array("torque_limit_nm")
        residuals = []
        for m in states[-20:]:
            # Damping: tau = -kd dq, with no position term left.
            tau, dq = np.array(m.effort_nm), np.array(m.velocity_radps)
            residuals.append(np.abs(tau - np.clip(-damping_kd * dq, -limit, limit)).max())
        # 2 N m: the reported torque is the one of the last physics step, dq the current one, so a foot or a link
        # hitting the floor in between leaves a few N m in one message or two (CI saw 3 N m once). A position term
        # left over (kp 40 on a collapsing robot) would be tens of N m in every message, hence the count.
        assert sum(r < 2.0 for r in residuals) >= 15, np.round(residuals, 2)
        status = iface.latest_status(len(iface.statuses))
        assert status.metrics.get("command_timeouts", 0) >= 1
