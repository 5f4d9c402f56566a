"""The go2_arx5 robot spec: the only place its joint names and order, default pose, gains, limits, action scale,
SDK order map, EE site, camera and contact bodies are stated. Simulator, training, WBC and gateway read it;
go2_arx5.xml must agree with it (tests/test_robot_model.py checks every value that appears in both).

Sources: ../shared/facts/robot-go2-arx5.md and facts/wbc-training.md. Where they give two values, the choice and
its reason are written beside the value.
"""

from __future__ import annotations

import math
from pathlib import Path

from umi_robots.spec import CameraSpec, RobotSpec

_HERE = Path(__file__).resolve().parent

LEGS = ("FL", "FR", "RL", "RR")  # the body tree's (and our policy's) leg order
LEG_JOINTS = ("hip", "thigh", "calf")
ARM_JOINTS = ("joint1", "joint2", "joint3", "joint4", "joint5", "joint6")

# Unitree's SDK (LowCmd / LowState motor index) orders the legs FR, FL, RR, RL. Index i of this tuple is the SDK
# motor index of our joint i (first 12 joints): our FL hip (0) is SDK motor 3, our FR hip (3) is SDK motor 0, ...
_SDK_LEG_ORDER = ("FR", "FL", "RR", "RL")
UNITREE_SDK_MOTOR_INDEX = tuple(
    _SDK_LEG_ORDER.index(leg) * 3 + j for leg in LEGS for j in range(3)
)

SPEC = RobotSpec(
    name="go2_arx5",
    mjcf_path=_HERE / "go2_arx5.xml",
    scene_path=_HERE / "scene.xml",
    joint_names=tuple(f"{leg}_{j}_joint" for leg in LEGS for j in LEG_JOINTS) + ARM_JOINTS,
    # Official default joint offsets (action origin): legs FL, FR, RL, RR; arm (0, 0.3, 0.5, 0, 0, 0).
    default_joint_pos_rad=(
        0.1, 0.8, -1.5,
        -0.1, 0.8, -1.5,
        0.1, 1.0, -1.5,
        -0.1, 1.0, -1.5,
        0.0, 0.3, 0.5, 0.0, 0.0, 0.0,
    ),
    # Official sim gains (PD at physics rate): legs kp 40, kd 1; arm kp (100, 100, 100, 20, 20, 5),
    # kd (3, 3, 3, 2, 1, 0.5).
    kp=(40.0,) * 12 + (100.0, 100.0, 100.0, 20.0, 20.0, 5.0),
    kd=(1.0,) * 12 + (3.0, 3.0, 3.0, 2.0, 1.0, 0.5),
    # Damping mode (command timeout, e-stop, MODE_DAMPING without gains): kp 0 and these kd. A choice: twice the
    # legs' position kd so a falling robot sags slowly; the arm keeps its position kd.
    damping_kd=(2.0,) * 12 + (3.0, 3.0, 3.0, 2.0, 1.0, 0.5),
    # Hardware torque limits, N m: Go2 hip/thigh 23.7, calf 45.43 (Menagerie = Unitree's motor spec); ARX5 arm
    # (30, 40, 30, 15, 10, 10) (arx5-sdk). Chosen over the official sim's (35.278, 35.278, 44.4) and
    # (20, 20, 15, 7, 5, 5), which the authors flagged as uncertain: the simulator must not grant torque the
    # motors do not have.
    torque_limit_nm=(23.7, 23.7, 45.43) * 4 + (30.0, 40.0, 30.0, 15.0, 10.0, 10.0),
    # Joint ranges, rad: Go2 from Menagerie; arm from the official URDF (the ranges the official WBC was trained
    # with; the arm's hardware limits from arx5-sdk are narrower on joints 1-3 and apply in the gateway).
    joint_range_rad=(
        (-1.0472, 1.0472), (-1.5708, 3.4907), (-2.7227, -0.83776),
        (-1.0472, 1.0472), (-1.5708, 3.4907), (-2.7227, -0.83776),
        (-1.0472, 1.0472), (-0.5236, 4.5379), (-2.7227, -0.83776),
        (-1.0472, 1.0472), (-0.5236, 4.5379), (-2.7227, -0.83776),
        (-math.pi, math.pi), (0.0, 3.665), (0.0, math.pi),
        (-math.pi / 2, math.pi / 2), (-math.pi / 2, math.pi / 2), (-math.pi / 2, math.pi / 2),
    ),
    # Executors (sim, gateway) clip commanded gains to [0, ratio x the spec gains]: a command can stiffen a joint
    # within the training's kp/kd randomisation range (x0.5-1.5) and a little beyond, not arbitrarily.
    gain_limit_ratio=2.0,
    # q* = action_scale * a + default offset (facts/wbc-training.md).
    action_scale=0.25,
    total_mass_kg=18.879,  # official; the MJCF sums to 18.877
    unitree_sdk_motor_index=UNITREE_SDK_MOTOR_INDEX,
    base_body="base",
    imu_site="imu",
    imu_sensors=("imu_quat", "imu_gyro", "imu_acc"),
    tcp_site="tcp",
    camera=CameraSpec(name="wrist_camera", frame_id="wrist_camera", parent_body="link6", fovy_deg=90.0),
    foot_geoms=tuple(f"{leg}_foot" for leg in LEGS),
    # Contacts that end an episode (official: > 1 N on trunk, hips, thighs or arm links 1-5); calves and the gripper
    # may touch things.
    termination_bodies=("base",) + tuple(f"{leg}_{p}" for leg in LEGS for p in ("hip", "thigh"))
    + ("arm_base", "link1", "link2", "link3", "link4", "link5"),
    # The paper's survival (evaluation): no contact but the feet's and the gripper's (its fingers are link6 geoms).
    survival_allowed_bodies=("link6",),
    gripper_width_range_m=(0.0, 0.088),
    # Electrical power as the paper reports it (official constants): sum |tau| * Kt * V, Kt per joint, V = 30.
    power_kt=(0.63895,) * 12 + (1.4, 1.4, 1.4, 0.424, 0.424, 0.424),
    power_voltage_v=30.0,
    payload_body="payload",
    home_keyframe="home",
)
