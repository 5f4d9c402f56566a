"""The go2_arx5 model against the facts (../shared/facts/robot-go2-arx5.md) and against its own spec."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from umi_robots import load_spec
from umi_sim.check import stand_check
from umi_sim.model import RobotModel

SPEC = load_spec("go2_arx5")

# The facts, restated here on purpose: the test is the independent reading of the fact sheet.
FACT_TOTAL_MASS_KG = 18.88
FACT_LEG_RANGES = {
    "hip": (-1.0472, 1.0472), "front_thigh": (-1.5708, 3.4907), "rear_thigh": (-0.5236, 4.5379),
    "calf": (-2.7227, -0.83776),
}
FACT_ARM_RANGES_URDF = [(-math.pi, math.pi), (0.0, 3.665), (0.0, math.pi)] + [(-math.pi / 2, math.pi / 2)] * 3
FACT_LEG_TORQUE_NM = {"hip": 23.7, "thigh": 23.7, "calf": 45.43}
FACT_ARM_TORQUE_NM = [30.0, 40.0, 30.0, 15.0, 10.0, 10.0]
FACT_DEFAULT_LEGS = {"FL": (0.1, 0.8, -1.5), "FR": (-0.1, 0.8, -1.5), "RL": (0.1, 1.0, -1.5), "RR": (-0.1, 1.0, -1.5)}


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel(SPEC)


def test_total_mass_within_one_percent(model):
    assert model.total_mass_kg == pytest.approx(FACT_TOTAL_MASS_KG, rel=0.01)
    assert SPEC.total_mass_kg == pytest.approx(FACT_TOTAL_MASS_KG, rel=0.01)


def test_joints_ranges_and_torque_limits_are_the_facts(model):
    assert model.n_joints == 18
    for i, name in enumerate(SPEC.joint_names[:12]):
        leg, part = name.split("_")[:2]
        key = part if part != "thigh" else ("front_thigh" if leg[0] == "F" else "rear_thigh")
        assert SPEC.joint_range_rad[i] == pytest.approx(FACT_LEG_RANGES[key]), name
        assert SPEC.torque_limit_nm[i] == FACT_LEG_TORQUE_NM[part], name
    assert np.array(SPEC.joint_range_rad[12:]) == pytest.approx(np.array(FACT_ARM_RANGES_URDF), abs=1e-5)
    assert list(SPEC.torque_limit_nm[12:]) == FACT_ARM_TORQUE_NM
    # ... and the MJCF says the same as the spec (RobotModel also refuses a mismatch of the torque limits).
    assert model.joint_range_rad() == pytest.approx(np.array(SPEC.joint_range_rad), abs=1e-5)
    assert model.mj.actuator_ctrlrange[:, 1] == pytest.approx(SPEC.array("torque_limit_nm"))
    for i in range(model.mj.nu):
        assert model.mj.actuator_ctrllimited[i]


def test_default_pose_gains_and_action_scale(model):
    legs = [v for leg in ("FL", "FR", "RL", "RR") for v in FACT_DEFAULT_LEGS[leg]]
    assert list(SPEC.default_joint_pos_rad) == pytest.approx(legs + [0, 0.3, 0.5, 0, 0, 0])
    assert model.home_qpos[7:] == pytest.approx(SPEC.array("default_joint_pos_rad"))
    assert list(SPEC.kp) == [40.0] * 12 + [100, 100, 100, 20, 20, 5]
    assert list(SPEC.kd) == [1.0] * 12 + [3, 3, 3, 2, 1, 0.5]
    assert SPEC.action_scale == 0.25


def test_unitree_sdk_order_map_round_trips():
    # SDK order is FR, FL, RR, RL: our FL hip (index 0) is SDK motor 3, our FR calf (5) is SDK motor 2.
    assert SPEC.unitree_sdk_motor_index[0] == 3 and SPEC.unitree_sdk_motor_index[5] == 2
    ours = np.arange(12, dtype=float)
    sdk = SPEC.legs_to_sdk(ours)
    assert sdk[0:3] == pytest.approx([3, 4, 5])  # SDK FR = our FR
    assert sdk[9:12] == pytest.approx([6, 7, 8])  # SDK RL = our RL
    assert SPEC.legs_from_sdk(sdk) == pytest.approx(ours)
    batch = np.random.default_rng(0).normal(size=(5, 12))
    assert SPEC.legs_from_sdk(SPEC.legs_to_sdk(batch)) == pytest.approx(batch)


def test_joint_order_crc_is_of_the_names():
    import zlib

    assert SPEC.joint_order_crc32 == zlib.crc32(",".join(SPEC.joint_names).encode())
    assert SPEC.joint_names[0] == "FL_hip_joint" and SPEC.joint_names[12] == "joint1"


def test_tcp_follows_the_umi_convention_and_the_camera_sees_forward(model):
    d = mujoco.MjData(model.mj)
    d.qpos[:] = model.home_qpos
    mujoco.mj_forward(model.mj, d)
    tcp = d.site_xmat[model.tcp_site_id].reshape(3, 3)
    link6 = d.xmat[model.mj.body("link6").id].reshape(3, 3)
    # z of the TCP points out of the gripper: link6's x axis; 0.22 m from link6 along it.
    assert tcp[:, 2] == pytest.approx(link6[:, 0], abs=1e-9)
    assert np.linalg.norm(d.site_xpos[model.tcp_site_id] - d.xpos[model.mj.body("link6").id]) == pytest.approx(0.22)
    # The camera (MuJoCo looks along -z) looks where the TCP z points; the TCP is 0.086 m below it, 0.21965 ahead.
    cam_rot = d.cam_xmat[model.camera_id].reshape(3, 3)
    assert -cam_rot[:, 2] == pytest.approx(tcp[:, 2], abs=1e-9)
    offset_in_cam = cam_rot.T @ (d.site_xpos[model.tcp_site_id] - d.cam_xpos[model.camera_id])
    # OpenCV axes (x right, y down, z forward) = MuJoCo camera axes with y and z flipped.
    assert [offset_in_cam[0], -offset_in_cam[1], -offset_in_cam[2]] == pytest.approx([0, 0.086, 0.21965], abs=1e-9)


def test_foot_and_termination_contacts_are_modelled(model):
    assert [model.mj.geom(g).type for g in SPEC.foot_geoms] == [mujoco.mjtGeom.mjGEOM_SPHERE] * 4
    assert set(SPEC.termination_bodies) <= set(model.contact_bodies)
    # The survival metric counts every body's contact but the gripper's (feet have touch sensors, not these).
    counted = {b for b, m in zip(model.contact_bodies, model.survival_mask, strict=True) if m}
    assert counted == set(model.contact_bodies) - {"link6"} and "FL_calf" in counted
    for body in ("base", "FL_hip", "FL_thigh", "link2"):
        geoms = [g for g in range(model.mj.ngeom) if model.mj.geom_bodyid[g] == model.mj.body(body).id]
        assert any(model.mj.geom_contype[g] for g in geoms), f"{body} has no collision geom"


@pytest.mark.parametrize("backend", ["mujoco", "warp"])
def test_ten_second_stand_holds(backend):
    # Bound from the issue: trunk drift < 3 cm after settling, no contact but the feet. MuJoCo Warp runs on the CPU
    # here (one world, ~15-20 ms a step): the slowest test of the file.
    r = stand_check(backend, seconds=10.0, device="cpu" if backend == "warp" else None)
    assert r.stand_height_drift_m < 0.03, r
    assert r.non_foot_contacts == [], r
    assert 0.2 < r.stand_height_m < 0.35, r


@pytest.mark.parametrize("friction", [0.1, 8.0])  # the ends of the training randomisation (facts)
def test_contact_stays_stiff_across_the_training_friction_range(friction):
    """Standing under the default PD for 1 s, the trunk height does not depend on the floor's friction and only
    the feet touch it (with pyramidal cones, friction 8 let the robot sink until it lay on the floor)."""
    model = RobotModel(SPEC)
    m = model.mj
    for g in (*model.foot_geom_ids, model.floor_geom_id):
        m.geom_friction[g, 0] = friction
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key(SPEC.home_keyframe).id)
    kp, kd, q0 = np.array(SPEC.kp), np.array(SPEC.kd), np.array(SPEC.default_joint_pos_rad)
    limit = np.array(SPEC.torque_limit_nm)
    for _ in range(200):
        d.ctrl[:] = np.clip(kp * (q0 - d.qpos[7:]) - kd * d.qvel[6:], -limit, limit)
        mujoco.mj_step(m, d)
    feet = set(model.foot_geom_ids)
    others = [m.geom(c.geom2).name for c in d.contact[: d.ncon] if c.geom1 not in feet and c.geom2 not in feet]
    assert others == []
    assert d.qpos[2] == pytest.approx(0.277, abs=0.01)
