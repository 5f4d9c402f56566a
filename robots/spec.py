"""The shape of a robot spec (robots/<name>/spec.py holds the values) and what is derived from it."""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class CameraSpec:
    name: str  # MJCF camera name
    frame_id: str  # CompressedImage.frame_id (OpenCV convention: x right, y down, z forward)
    parent_body: str
    fovy_deg: float  # vertical field of view of the pinhole model

    def intrinsics_px(self, width_px: int, height_px: int) -> tuple[float, float, float, float]:
        """(fx, fy, cx, cy) of the pinhole camera MuJoCo renders at this size (square pixels)."""
        fy = 0.5 * height_px / np.tan(np.deg2rad(self.fovy_deg) / 2.0)
        return fy, fy, (width_px - 1) / 2.0, (height_px - 1) / 2.0


@dataclass(frozen=True)
class RobotSpec:
    name: str
    mjcf_path: Path  # the robot alone
    scene_path: Path  # the robot in its simulated world (floor, lights, props)
    joint_names: tuple[str, ...]  # THE joint order of every per-joint array in this project
    default_joint_pos_rad: tuple[float, ...]
    kp: tuple[float, ...]
    kd: tuple[float, ...]
    damping_kd: tuple[float, ...]
    torque_limit_nm: tuple[float, ...]
    joint_range_rad: tuple[tuple[float, float], ...]
    gain_limit_ratio: float
    action_scale: float
    total_mass_kg: float
    unitree_sdk_motor_index: tuple[int, ...]  # SDK motor index of each of our leg joints (first 12)
    base_body: str
    imu_site: str
    imu_sensors: tuple[str, str, str]  # framequat, gyro, accelerometer sensor names
    tcp_site: str
    camera: CameraSpec
    foot_geoms: tuple[str, ...]
    termination_bodies: tuple[str, ...]
    survival_allowed_bodies: tuple[str, ...]  # besides the feet, the bodies whose contacts the paper's survival allows
    gripper_width_range_m: tuple[float, float]
    payload_body: str  # massless body at the TCP; the simulator gives it a mass to model a held payload
    power_kt: tuple[float, ...]  # per joint, for the paper's power figure (umi wbc eval)
    power_voltage_v: float
    home_keyframe: str
    _arrays: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        for name in ("default_joint_pos_rad", "kp", "kd", "damping_kd", "torque_limit_nm", "joint_range_rad",
                     "power_kt"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"robot spec {self.name}: {name} has {len(getattr(self, name))} entries, not {n}")
        if sorted(self.unitree_sdk_motor_index) != list(range(len(self.unitree_sdk_motor_index))):
            raise ValueError(f"robot spec {self.name}: unitree_sdk_motor_index is not a permutation")

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def joint_order_crc32(self) -> int:
        """CRC32 of the comma-joined joint names: JointState/JointCommand carry it so a wrong order is refused."""
        return zlib.crc32(",".join(self.joint_names).encode())

    def array(self, name: str) -> np.ndarray:
        """A per-joint field as a read-only float64 array (cached): kp, kd, torque_limit_nm, joint_range_rad, ..."""
        if name not in self._arrays:
            a = np.asarray(getattr(self, name), dtype=np.float64)
            a.setflags(write=False)
            self._arrays[name] = a
        return self._arrays[name]

    # The Unitree SDK order map, in both directions (legs only; the arm has its own SDK).
    def legs_to_sdk(self, legs_ours: np.ndarray) -> np.ndarray:
        out = np.empty_like(legs_ours)
        out[..., list(self.unitree_sdk_motor_index)] = legs_ours
        return out

    def legs_from_sdk(self, legs_sdk: np.ndarray) -> np.ndarray:
        return legs_sdk[..., list(self.unitree_sdk_motor_index)]
