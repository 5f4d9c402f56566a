"""The toss's object for the wrist camera (umi_sim.prop): its rules and the simulator moving it (the
demonstrations draw it as the simulator's camera does: tests/test_policy_train.py)."""

from __future__ import annotations

import numpy as np
import pytest
from sim_helpers import Sim

from umi_core import msgs
from umi_robots import load_spec
from umi_sim.prop import GRAVITY_MPS2, Prop
from umi_traj.rotations import quat_from_axis_angle, quat_to_matrix

SPEC = load_spec()
IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def test_the_prop_rests_until_the_fingers_close_on_it_near_the_tcp():
    prop = Prop([0.5, 0.0, 0.4], size_m=0.04, grasp_radius_m=0.03)
    assert prop.update(0.0, [0.5, 0.0, 0.5], IDENTITY, 0.02) is None  # closed, but 10 cm away
    assert prop.update(0.1, [0.5, 0.0, 0.41], IDENTITY, 0.08) is None  # near, but open
    assert prop.state == Prop.RESTING and np.allclose(prop.pos_m, [0.5, 0.0, 0.4])
    ev = prop.update(0.2, [0.51, 0.0, 0.41], IDENTITY, 0.044)  # within 3 cm, narrower than 4 + 0.5 cm
    assert ev.name == "grasped" and prop.state == Prop.HELD


def test_a_held_prop_keeps_its_pose_in_the_tcp_frame():
    prop = Prop([0.5, 0.0, 0.4], size_m=0.04)
    prop.update(0.0, [0.5, 0.02, 0.4], IDENTITY, 0.04)
    q = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.pi / 2)  # the TCP turns 90 deg about z and moves
    prop.update(0.1, [0.0, 0.0, 0.6], q, 0.04)
    # The prop was 2 cm along -y of the TCP; turned, that offset is along +x.
    assert np.allclose(prop.pos_m, [0.02, 0.0, 0.6], atol=1e-9)
    assert np.allclose(quat_to_matrix(prop.quat_wxyz), quat_to_matrix(q), atol=1e-9)
    assert prop.state == Prop.HELD


def test_a_released_prop_flies_with_the_tcps_velocity_and_lands():
    prop = Prop([0.0, 0.0, 0.5], size_m=0.04)
    prop.update(0.0, [0.0, 0.0, 0.5], IDENTITY, 0.04)
    prop.update(1.0, [0.0, 0.0, 0.5], IDENTITY, 0.045)  # opening, not yet past 4 + 1 cm: still held
    assert prop.state == Prop.HELD
    ev = prop.update(1.01, [0.02, 0.0, 0.51], IDENTITY, 0.06)  # 2 m/s forward, 1 m/s up over the last 10 ms
    assert ev.name == "released" and ev.speed_mps == pytest.approx(np.hypot(2.0, 1.0))
    prop.update(1.11, [0.0, 0.0, 0.0], IDENTITY, 0.08)  # the TCP no longer matters
    assert np.allclose(prop.pos_m, [0.02 + 0.2, 0.0, 0.51 + 0.1 - 0.5 * GRAVITY_MPS2 * 0.01])
    t_land = 1.01 + (1.0 + np.sqrt(1.0 + 2 * GRAVITY_MPS2 * (0.51 - 0.02))) / GRAVITY_MPS2
    assert prop.update(t_land - 1e-3, [0, 0, 0], IDENTITY, 0.08) is None
    assert prop.update(t_land + 0.5, [0, 0, 0], IDENTITY, 0.08).name == "landed"
    landed = prop.pos_m.copy()
    assert landed[2] == pytest.approx(0.02) and landed[0] == pytest.approx(0.02 + 2.0 * (t_land - 1.01))
    assert prop.update(t_land + 2.0, [0.0, 0.0, 0.0], IDENTITY, 0.0) is None  # closing on the floor: it stays
    assert np.allclose(prop.pos_m, landed) and prop.state == Prop.LANDED


def test_a_prop_needs_a_finite_place():
    with pytest.raises(ValueError, match="finite position"):
        Prop([0.0, np.nan, 0.3])


def test_the_simulator_moves_its_prop_with_the_gripper(tmp_path):
    """params.prop at the standing TCP: closing the gripper there grasps it at once (the simulator's robot starts
    settled, where the demonstrations' stands), opening drops it to the floor; each is an event of the simulator's."""
    from umi_policy.sim_demos import standing_tcp_in_world
    from umi_sim.model import RobotModel

    tcp = standing_tcp_in_world(RobotModel())[:3, 3]
    x, y, z = (float(v) for v in tcp)
    sim = Sim(tmp_path, "{backend: mujoco, lockstep: true, camera_rate_hz: 0, "
                        f"prop: {{position_m: [{x}, {y}, {z}], size_m: 0.03}}}}")
    try:
        sim.wait_ready()  # standing settled from t = 0 (settle_s), where the demonstrations' robot stands
        cmd = msgs.JointCommand(mode=msgs.JointCommand.MODE_POSITION, joint_order_crc32=SPEC.joint_order_crc32)
        cmd.position_rad.extend(SPEC.array("default_joint_pos_rad").tolist())
        pub = sim.bus.publisher("joints/command")
        for width in (0.02, 0.08):  # close on it, then open: it falls from the TCP's height
            cmd.gripper_width_m = width
            pub.publish(cmd)
            sim.step(1)  # the command is queued on this step's message
            sim.step(100)  # 0.5 s: past the control latency
        sim.step(100)
    finally:
        out = sim.close()
    assert "prop grasped" in out and "prop released" in out and "prop landed" in out, out[-3000:]
    assert out.index("prop grasped") < out.index("prop released") < out.index("prop landed")
