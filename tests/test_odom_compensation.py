"""Latency compensation: leg-kinematics base velocity against MuJoCo's full floating-base model, forward
integration of a delayed pose, the reasons it declines, and the bench as a smoke test."""

from __future__ import annotations

import math

import numpy as np
import pytest

from umi_core import msgs
from umi_odom.geometry import matrix_to_quat, quat_to_matrix, rpy_to_matrix, yaw_of

mujoco = pytest.importorskip("mujoco")

from umi_odom.compensation import CompensationConfig, Compensator, LegKinematics  # noqa: E402
from umi_robots import load_spec  # noqa: E402

SPEC = load_spec()


class StanceModel:
    """The robot's full floating-base model: joint velocities that keep every foot's contact point still in the
    world for a given base twist (what a stance leg does), computed independently of LegKinematics."""

    def __init__(self):
        self.m = mujoco.MjModel.from_xml_path(str(SPEC.mjcf_path))
        self.d = mujoco.MjData(self.m)
        self.qadr = [self.m.joint(n).qposadr[0] for n in SPEC.joint_names]
        self.dofs = [self.m.joint(n).dofadr[0] for n in SPEC.joint_names]

    def stance_dq(self, q, base_pos, base_quat, v_world, w_body) -> np.ndarray:
        m, d = self.m, self.d
        d.qpos[:3], d.qpos[3:7] = base_pos, base_quat
        d.qpos[self.qadr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        dq = np.zeros(len(SPEC.joint_names))
        base_qvel = np.concatenate([v_world, w_body])  # free joint: world linear, body-frame angular
        jac = np.zeros((3, m.nv))
        for leg, geom_name in enumerate(SPEC.foot_geoms):
            g = m.geom(geom_name)
            point = d.geom_xpos[g.id] - g.size[0] * np.array([0.0, 0.0, 1.0])
            mujoco.mj_jac(m, d, jac, None, point, g.bodyid[0])
            cols = [self.dofs[3 * leg + j] for j in range(3)]  # this leg's hip, thigh, calf
            dq[3 * leg:3 * leg + 3] = np.linalg.solve(jac[:, cols], -jac[:, :6] @ base_qvel)
        return dq


def test_leg_kinematics_recovers_the_base_velocity_of_stance_legs():
    rng = np.random.default_rng(0)
    legs, stance = LegKinematics(SPEC), StanceModel()
    out = np.zeros(3)
    for _ in range(20):
        q = np.array(SPEC.default_joint_pos_rad) + rng.normal(0, 0.1, SPEC.n_joints)
        rot = rpy_to_matrix(*rng.normal(0, 0.15, 3))
        quat = matrix_to_quat(rot)
        v_world, w_body = rng.normal(0, 0.3, 3), rng.normal(0, 0.5, 3)
        dq = stance.stance_dq(q, rng.normal(0, 1, 3), quat, v_world, w_body)
        n = legs.base_velocity(q, dq, w_body, np.ones(4, dtype=bool), rot.T @ [0, 0, 1], out)
        assert n == 4
        assert out == pytest.approx(rot.T @ v_world, abs=1e-9)  # base frame
    # Any subset of stance feet gives the same answer; none leaves the output alone.
    assert legs.base_velocity(q, dq, w_body, np.array([True, False, False, True]), rot.T @ [0, 0, 1], out) == 2
    assert out == pytest.approx(rot.T @ v_world, abs=1e-9)
    out[:] = 7.0
    assert legs.base_velocity(q, dq, w_body, np.zeros(4, dtype=bool), rot.T @ [0, 0, 1], out) == 0
    assert (out == 7.0).all()


def _joint_state(stamp_ns: int, dq, gyro) -> msgs.JointState:
    js = msgs.JointState(joint_order_crc32=SPEC.joint_order_crc32)
    js.header.stamp_ns = stamp_ns
    js.position_rad.extend(SPEC.default_joint_pos_rad)
    js.velocity_radps.extend(dq)
    js.imu.orientation.w = 1.0
    js.imu.angular_velocity_radps.x, js.imu.angular_velocity_radps.y, js.imu.angular_velocity_radps.z = gyro
    js.foot_contact.extend([True] * 4)
    return js


def _constant_twist_pose(t_s: float, v_body, w_z: float):
    """Base pose after t_s of a constant base-frame twist (v, yaw rate w_z) from the origin: closed form."""
    yaw = w_z * t_s
    s, c = math.sin(yaw), math.cos(yaw)
    vx, vy, vz = v_body
    x = (s * vx + (c - 1) * vy) / w_z
    y = ((1 - c) * vx + s * vy) / w_z
    return np.array([x, y, 0.3 + vz * t_s]), np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def test_constant_base_velocity_delay_is_compensated():
    v_body, w_z, latency_s, dt_s = np.array([0.3, 0.1, 0.0]), 0.4, 0.14, 0.005
    comp = Compensator(SPEC, CompensationConfig(enabled=True))
    stance = StanceModel()
    q = np.array(SPEC.default_joint_pos_rad)
    t0_ns = 1_700_000_000_000_000_000
    for k in range(200):  # 1 s of joint states at 200 Hz
        t_s = k * dt_s
        position, quat = _constant_twist_pose(t_s, v_body, w_z)
        v_world = quat_to_matrix(quat) @ v_body
        dq = stance.stance_dq(q, position, quat, v_world, [0.0, 0.0, w_z])
        assert comp.on_joint_state(_joint_state(t0_ns + int(round(t_s * 1e9)), dq, (0.0, 0.0, w_z)))
    now_s = 199 * dt_s
    measured_s = now_s - latency_s
    m_pos, m_quat = _constant_twist_pose(measured_s, v_body, w_z)
    true_pos, true_quat = _constant_twist_pose(now_s, v_body, w_z)
    stamp_ns, now_ns = t0_ns + int(round(measured_s * 1e9)), t0_ns + int(round(now_s * 1e9))
    (pos, quat), why = comp.predict(stamp_ns, m_pos, m_quat, now_ns)
    assert why is None
    uncompensated_m = np.linalg.norm(m_pos - true_pos)
    assert uncompensated_m == pytest.approx(np.linalg.norm(v_body) * latency_s, rel=0.01)
    assert np.linalg.norm(pos - true_pos) < 0.01 * uncompensated_m
    assert yaw_of(quat_to_matrix(quat)) == pytest.approx(yaw_of(quat_to_matrix(true_quat)), abs=1e-9)
    v, w = comp.latest_twist()
    assert v == pytest.approx(v_body, abs=1e-9) and w == pytest.approx([0, 0, w_z])


def test_compensator_declines_without_fresh_joint_states_and_counts_bad_ones():
    comp = Compensator(SPEC, CompensationConfig(enabled=True, max_horizon_s=0.5, max_joint_state_age_s=0.05))
    pose = (np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))
    assert comp.predict(0, *pose, 1_000)[1] == "no_joint_state"
    zero = [0.0] * SPEC.n_joints
    t0 = 10_000_000_000
    assert comp.on_joint_state(_joint_state(t0, zero, (0, 0, 0)))
    assert comp.predict(t0, *pose, t0 + 100_000_000)[1] == "joint_state_stale"
    assert comp.predict(t0 - 600_000_000, *pose, t0 + 10_000_000)[1] == "measurement_too_old"
    # A measurement older than the history is integrated from the oldest sample on, and counted.
    (p, _), why = comp.predict(t0 - 100_000_000, *pose, t0 + 10_000_000)
    assert why is None and comp.partial == 1 and p == pytest.approx(np.zeros(3))
    wrong = _joint_state(t0 + 1, zero, (0, 0, 0))
    wrong.joint_order_crc32 = 12345
    short = _joint_state(t0 + 2, zero[:12], (0, 0, 0))
    assert not comp.on_joint_state(wrong) and not comp.on_joint_state(short)
    assert not comp.on_joint_state(_joint_state(t0, zero, (0, 0, 0)))  # a duplicate stamp keeps the buffer sorted
    metrics = comp.metrics()
    assert metrics["compensation_joint_state_wrong_order"] == 1
    assert metrics["compensation_joint_state_bad_length"] == 1
    assert metrics["compensation_joint_state_out_of_order"] == 1
    assert metrics["compensation_joint_states"] == 1


def test_flight_phase_holds_the_last_leg_velocity():
    comp = Compensator(SPEC, CompensationConfig(enabled=True))
    stance = StanceModel()
    q = np.array(SPEC.default_joint_pos_rad)
    dq = stance.stance_dq(q, [0, 0, 0.3], [1, 0, 0, 0], [0.2, 0.0, 0.0], [0, 0, 0])
    comp.on_joint_state(_joint_state(1_000_000_000, dq, (0, 0, 0)))
    airborne = _joint_state(1_005_000_000, [0.0] * SPEC.n_joints, (0, 0, 0))
    airborne.foot_contact[:] = [False] * 4
    comp.on_joint_state(airborne)
    v, _ = comp.latest_twist()
    assert v == pytest.approx([0.2, 0.0, 0.0], abs=1e-9) and comp.flight_samples == 1


def test_bench_runs_and_compensation_helps_with_ideal_sensors():
    from umi_odom.bench import run_odom_bench

    result = run_odom_bench(seconds=2.0, latency_ms=140.0)
    assert {(s.scenario, s.sensors) for s in result.scenarios} >= {("sway", "ideal"), ("sway+pushes", "noisy")}
    for s in result.scenarios:
        assert s.samples > 80 and s.uncompensated.position_mean_m > 0
        assert s.falls == 0
    ideal = next(s for s in result.scenarios if s.scenario == "sway" and s.sensors == "ideal")
    assert ideal.ratio_position_mean < 1.0 and ideal.ratio_yaw_mean < 1.0  # coarse: it does not make it worse
