"""The robot's MuJoCo model with every index the simulator needs, resolved once by name from the robot spec.

Both backends (MuJoCo on the CPU, MuJoCo Warp) and `umi sim check` read the simulated robot through this class,
so joint order, sensor layout and contact bodies are looked up in exactly one place.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from umi_robots import RobotSpec, load_spec
from umi_sim.prop import PROP_BODY

FREE_QPOS = 7  # a free joint's qpos: position (3) + quaternion (4)
FREE_QVEL = 6  # its qvel: linear velocity in the world frame (3) + angular velocity in the body frame (3)
# A foot touches the ground when its normal force exceeds this (N); filters solver noise of resting contacts.
FOOT_CONTACT_THRESHOLD_N = 1.0


class ModelSpecMismatch(ValueError):
    """The MJCF disagrees with the robot spec (joint order, actuators, sensors): fix one of them."""


@dataclass(frozen=True)
class SensorSlice:
    start: int
    size: int

    def of(self, sensordata: np.ndarray) -> np.ndarray:
        return sensordata[..., self.start:self.start + self.size]


class RobotModel:
    """A compiled scene of one robot plus the indices into its qpos, qvel, ctrl and sensordata."""

    def __init__(self, spec: RobotSpec | None = None, scene: bool = True):
        self.spec = spec or load_spec()
        path = self.spec.scene_path if scene else self.spec.mjcf_path
        self.mj = mujoco.MjModel.from_xml_path(str(path))
        m = self.mj
        self.dt_s = float(m.opt.timestep)
        self.n_joints = self.spec.n_joints

        base_jnt = m.body(self.spec.base_body).jntadr[0]
        if m.jnt_type[base_jnt] != mujoco.mjtJoint.mjJNT_FREE or m.jnt_qposadr[base_jnt] != 0:
            raise ModelSpecMismatch(f"{path}: the base body {self.spec.base_body!r} must carry the first (free) joint")
        self.qpos_adr = np.array([m.joint(n).qposadr[0] for n in self.spec.joint_names])
        self.qvel_adr = np.array([m.joint(n).dofadr[0] for n in self.spec.joint_names])
        expected = np.arange(FREE_QPOS, FREE_QPOS + self.n_joints)
        if not np.array_equal(self.qpos_adr, expected):
            raise ModelSpecMismatch(
                f"{path}: joints are not in the spec's order after the free joint (qpos addresses {self.qpos_adr})"
            )
        # Actuators must drive the spec's joints in the spec's order: ctrl[i] is the torque of joint i.
        actuated = [m.joint(m.actuator_trnid[i, 0]).name for i in range(m.nu)]
        if actuated != list(self.spec.joint_names):
            raise ModelSpecMismatch(f"{path}: actuators drive {actuated}, not the spec's joints in order")
        if not np.allclose(m.actuator_ctrlrange[:, 1], self.spec.array("torque_limit_nm")):
            raise ModelSpecMismatch(f"{path}: actuator ctrlrange differs from the spec's torque limits")

        self.base_body_id = m.body(self.spec.base_body).id
        self.tcp_site_id = m.site(self.spec.tcp_site).id
        self.payload_body_id = m.body(self.spec.payload_body).id
        self.camera_id = m.camera(self.spec.camera.name).id
        quat, gyro, acc = self.spec.imu_sensors
        self.imu_quat = self._sensor(quat, 4)
        self.imu_gyro = self._sensor(gyro, 3)
        self.imu_acc = self._sensor(acc, 3)
        # Foot forces come from touch sensors named <foot geom>_touch (one per foot, spec's foot order).
        self.foot_touch = [self._sensor(f"{g}_touch", 1) for g in self.spec.foot_geoms]
        self.foot_touch_adr = np.array([s.start for s in self.foot_touch])
        # Every other collision body has a contact sensor <body>_contact: data "found force" (1 + 3 values).
        self.contact_bodies: list[str] = []
        contact_adr = []
        for i in range(m.nsensor):
            if m.sensor_type[i] == mujoco.mjtSensor.mjSENS_CONTACT and m.sensor(i).name.endswith("_contact"):
                self.contact_bodies.append(m.sensor(i).name.removesuffix("_contact"))
                contact_adr.append(m.sensor_adr[i])
        self.contact_found_adr = np.array(contact_adr)
        missing = [b for b in self.spec.termination_bodies if b not in self.contact_bodies]
        if missing:
            raise ModelSpecMismatch(f"{path}: no contact sensor for termination bodies {missing}")
        self.termination_mask = np.array([b in self.spec.termination_bodies for b in self.contact_bodies])
        self.survival_mask = np.array([b not in self.spec.survival_allowed_bodies for b in self.contact_bodies])
        # sensordata entries computed in the acceleration stage (forces, accelerometer): MuJoCo Warp's step1 clears
        # them, so its backend keeps a copy from step2 (see backend_warp.py).
        self.acc_stage_mask = np.zeros(m.nsensordata, dtype=bool)
        for i in range(m.nsensor):
            if m.sensor_needstage[i] == mujoco.mjtStage.mjSTAGE_ACC:
                self.acc_stage_mask[m.sensor_adr[i]:m.sensor_adr[i] + m.sensor_dim[i]] = True
        self.foot_geom_ids = np.array([m.geom(g).id for g in self.spec.foot_geoms])
        self.floor_geom_id = m.geom("floor").id if scene else -1
        # The scene's prop (umi_sim.prop): a mocap body with one geom; -1 where the scene has none.
        prop = m.body(PROP_BODY) if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, PROP_BODY) >= 0 else None
        self.prop_mocap_id = int(prop.mocapid[0]) if prop is not None else -1
        self.prop_geom_id = int(prop.geomadr[0]) if prop is not None else -1

        key = m.key(self.spec.home_keyframe)
        self.home_qpos = np.array(key.qpos)
        if not np.allclose(self.home_qpos[FREE_QPOS:], self.spec.array("default_joint_pos_rad")):
            raise ModelSpecMismatch(f"{path}: keyframe {key.name!r} is not the spec's default joint pose")

    def _sensor(self, name: str, size: int) -> SensorSlice:
        try:
            s = self.mj.sensor(name)
        except KeyError:
            raise ModelSpecMismatch(f"the robot model has no sensor {name!r} (the spec names it)") from None
        if s.dim[0] != size:
            raise ModelSpecMismatch(f"sensor {name!r} has {s.dim[0]} values, expected {size}")
        return SensorSlice(int(s.adr[0]), size)

    @property
    def total_mass_kg(self) -> float:
        return float(self.mj.body_subtreemass[self.base_body_id])

    def joint_range_rad(self) -> np.ndarray:
        return np.array([self.mj.joint(n).range for n in self.spec.joint_names])

    def non_foot_contacts(self, sensordata: np.ndarray) -> list[str]:
        """Names of the non-foot bodies touching something (contact sensors' "found" counts)."""
        found = sensordata[self.contact_found_adr]
        return [b for b, n in zip(self.contact_bodies, found, strict=True) if n > 0]
