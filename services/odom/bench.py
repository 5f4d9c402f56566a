"""``umi bench odom``: does latency compensation help? Measured on a simulated robot, side by side in one run.

Plain MuJoCo on the robot's scene (robot spec): PD at physics rate (spec gains and torque limits) towards the
spec's default pose plus a slow sway of legs and arm, so the trunk shifts, bobs and turns with its feet planted;
a second scenario adds base pushes (a kick to the base's velocity every 2 s), after which feet slip. The base's true
pose, delayed by the latency, is the measurement (at 60 Hz, like ARKit); joints/state (q, dq, IMU, foot contacts)
goes at physics rate, as the robot publishes it, into the same Compensator the service uses. The error is against
the true pose at the time of use, with (predicted) and without (the delayed pose as it is) compensation.

Each scenario runs three times on the same trajectory: ideal sensors; noisy ones (assumed, not measured on a Go2:
joint velocity N(0, 0.05) rad/s, gyro N(0, 0.005) rad/s); noisy ones with the measurement's stamp believed 20 ms
too old (the latency is "about 140 ms", not known exactly: the compensator then integrates over 160 ms).
"""

from __future__ import annotations

import math
import platform
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from umi_core import msgs
from umi_odom.compensation import CompensationConfig, Compensator
from umi_odom.geometry import quat_to_matrix, yaw_of

JOINT_VELOCITY_NOISE_RADPS = 0.05
GYRO_NOISE_RADPS = 0.005
STAMP_ERROR_MS = 20.0
CONTACT_FORCE_N = 10.0  # a foot carrying less than this is not a stance foot (the robot thresholds foot force too)
PUSH_EVERY_S = 2.0
PUSH_LINEAR_MPS = 0.15  # std per horizontal axis of the kick
PUSH_YAW_RADPS = 0.5
SETTLE_S = 1.0


@dataclass
class ErrorStats:
    position_mean_m: float
    position_p95_m: float
    yaw_mean_deg: float
    yaw_p95_deg: float


@dataclass
class ScenarioResult:
    scenario: str  # "sway" or "sway+pushes"
    sensors: str  # "ideal", "noisy" or "noisy, stamp -20 ms"
    samples: int
    uncompensated: ErrorStats
    compensated: ErrorStats
    # compensated / uncompensated: < 1 means compensation helps
    ratio_position_mean: float
    ratio_position_p95: float
    ratio_yaw_mean: float
    ratio_yaw_p95: float
    not_predicted: int  # measurements the compensator declined (published as measured: counted as uncompensated)
    base_speed_mean_mps: float
    base_yaw_rate_mean_radps: float
    falls: int


@dataclass
class OdomBenchResult:
    robot: str
    seconds_per_scenario: float
    latency_ms: float
    measurement_rate_hz: float
    physics_dt_s: float
    seed: int
    mujoco_version: str
    machine: str
    scenarios: list[ScenarioResult] = field(default_factory=list)


def _stats(position_err_m: np.ndarray, yaw_err_rad: np.ndarray) -> ErrorStats:
    yaw_deg = np.degrees(yaw_err_rad)
    return ErrorStats(float(position_err_m.mean()), float(np.percentile(position_err_m, 95)),
                      float(yaw_deg.mean()), float(np.percentile(yaw_deg, 95)))


class _Robot:
    """The simulated robot: PD towards a swaying target, pushes, fall recovery, JointState as the robot sends it."""

    def __init__(self, spec, pushes: bool, rng: np.random.Generator):
        import mujoco

        self.mj = mujoco
        self.spec = spec
        self.model = mujoco.MjModel.from_xml_path(str(spec.scene_path))
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.dt_s = float(m.opt.timestep)
        self.key = m.key(spec.home_keyframe).id
        self.qadr = np.array([m.joint(n).qposadr[0] for n in spec.joint_names])
        self.vadr = np.array([m.joint(n).dofadr[0] for n in spec.joint_names])
        joint_ids = [m.joint(n).id for n in spec.joint_names]
        self.actuator = np.array([int(np.flatnonzero(m.actuator_trnid[:, 0] == j)[0]) for j in joint_ids])
        self.kp, self.kd = spec.array("kp"), spec.array("kd")
        self.torque_limit = spec.array("torque_limit_nm")
        self.default = spec.array("default_joint_pos_rad")
        self.base = m.body(spec.base_body).id
        self.base_qpos = int(m.jnt_qposadr[m.body(spec.base_body).jntadr[0]])
        self.base_dof = int(m.jnt_dofadr[m.body(spec.base_body).jntadr[0]])
        self.feet = [m.geom(g).id for g in spec.foot_geoms]
        quat, gyro, _ = spec.imu_sensors
        self.quat_adr = int(m.sensor_adr[m.sensor(quat).id])
        self.gyro_adr = int(m.sensor_adr[m.sensor(gyro).id])
        names = spec.joint_names
        leg = [i for i, n in enumerate(names) if any(p in n for p in ("_hip", "_thigh", "_calf"))]
        self.hips = [i for i in leg if "_hip" in names[i]]
        self.thighs = [i for i in leg if "_thigh" in names[i]]
        self.calves = [i for i in leg if "_calf" in names[i]]
        self.front = {i for i in leg if names[i].startswith("F")}
        self.arm = [i for i in range(len(names)) if i not in leg]
        self.pushes = pushes
        self.rng = rng
        self.falls = 0
        self._force = np.zeros(6)
        mujoco.mj_resetDataKeyframe(m, self.data, self.key)
        mujoco.mj_forward(m, self.data)

    def target(self, t: float) -> np.ndarray:
        """Default pose + sway: lateral shift (all hips), yaw twist (front vs rear hips), pitch (front vs rear
        thighs), height (thighs and calves), arm yaw and shoulder."""
        q = self.default.copy()
        lateral = 0.2 * math.sin(2 * math.pi * 0.5 * t)
        twist = 0.15 * math.sin(2 * math.pi * 0.4 * t)
        pitch = 0.1 * math.sin(2 * math.pi * 0.35 * t)
        height = 0.1 * math.sin(2 * math.pi * 0.3 * t)
        for i in self.hips:
            q[i] += lateral + (twist if i in self.front else -twist)
        for i in self.thighs:
            q[i] += height + (pitch if i in self.front else -pitch)
        for i in self.calves:
            q[i] -= 2.0 * height
        if len(self.arm) >= 2:
            q[self.arm[0]] += 1.0 * math.sin(2 * math.pi * 0.2 * t)
            q[self.arm[1]] += 0.3 * math.sin(2 * math.pi * 0.3 * t)
        return q

    def step(self, t: float) -> bool:
        """One physics step; True if the robot fell and was put back on its feet."""
        m, d = self.model, self.data
        q, dq = d.qpos[self.qadr], d.qvel[self.vadr]
        tau = self.kp * (self.target(t) - q) - self.kd * dq
        d.ctrl[self.actuator] = np.clip(tau, -self.torque_limit, self.torque_limit)
        if self.pushes and t > SETTLE_S and (t % PUSH_EVERY_S) < self.dt_s:
            d.qvel[self.base_dof:self.base_dof + 2] += self.rng.normal(0.0, PUSH_LINEAR_MPS, 2)
            d.qvel[self.base_dof + 5] += self.rng.normal(0.0, PUSH_YAW_RADPS)
        self.mj.mj_step(m, d)
        rot = d.xmat[self.base].reshape(3, 3)
        if rot[2, 2] < 0.8 or d.xpos[self.base][2] < 0.15:
            xy = d.qpos[self.base_qpos:self.base_qpos + 2].copy()
            self.mj.mj_resetDataKeyframe(m, d, self.key)
            d.qpos[self.base_qpos:self.base_qpos + 2] = xy
            self.mj.mj_forward(m, d)
            self.falls += 1
            return True
        return False

    def base_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.data.xpos[self.base].copy(), self.data.xquat[self.base].copy()

    def foot_contacts(self) -> list[bool]:
        d = self.data
        load = dict.fromkeys(self.feet, 0.0)
        for i in range(d.ncon):
            c = d.contact[i]
            for g in (c.geom1, c.geom2):
                if g in load:
                    self.mj.mj_contactForce(self.model, d, i, self._force)
                    load[g] += self._force[0]
        return [load[g] > CONTACT_FORCE_N for g in self.feet]

    def joint_state(self, msg: msgs.JointState, stamp_ns: int, noise: np.random.Generator | None) -> None:
        d = self.data
        dq = d.qvel[self.vadr].copy()
        gyro = d.sensordata[self.gyro_adr:self.gyro_adr + 3].copy()
        if noise is not None:
            dq += noise.normal(0.0, JOINT_VELOCITY_NOISE_RADPS, dq.shape)
            gyro += noise.normal(0.0, GYRO_NOISE_RADPS, 3)
        msg.Clear()
        msg.header.stamp_ns = stamp_ns
        msg.joint_order_crc32 = self.spec.joint_order_crc32
        msg.position_rad.extend(d.qpos[self.qadr].tolist())
        msg.velocity_radps.extend(dq.tolist())
        qw, qx, qy, qz = d.sensordata[self.quat_adr:self.quat_adr + 4]
        o = msg.imu.orientation
        o.w, o.x, o.y, o.z = float(qw), float(qx), float(qy), float(qz)
        g = msg.imu.angular_velocity_radps
        g.x, g.y, g.z = (float(v) for v in gyro)
        msg.foot_contact.extend(self.foot_contacts())


def _run_scenario(spec, scenario: str, seconds: float, latency_ms: float, measurement_rate_hz: float, seed: int,
                  progress: Callable[[float], None] | None) -> list[ScenarioResult]:
    rng = np.random.default_rng(seed)
    robot = _Robot(spec, pushes=scenario == "sway+pushes", rng=rng)
    dt_s = robot.dt_s
    cfg = CompensationConfig(enabled=True, robot_model=spec.name, joint_state_rate_hz=1.0 / dt_s,
                             history_s=max(1.0, 3.0 * latency_ms / 1e3), max_horizon_s=max(0.5, 2 * latency_ms / 1e3))
    stamp_error_ns = int(STAMP_ERROR_MS * 1e6)
    # name -> (compensator, sensor noise, error of the stamp the compensator is told)
    sensors = {
        "ideal": (Compensator(spec, cfg), None, 0),
        "noisy": (Compensator(spec, cfg), np.random.default_rng(seed + 1), 0),
        f"noisy, stamp -{STAMP_ERROR_MS:g} ms": (Compensator(spec, cfg), np.random.default_rng(seed + 1),
                                                 -stamp_error_ns),
    }
    delay_steps = int(round(latency_ms / 1e3 / dt_s))
    history: list[tuple[int, np.ndarray, np.ndarray]] = []  # (stamp_ns, position, quat) per step
    errors = {name: {"unc_p": [], "unc_y": [], "cmp_p": [], "cmp_y": [], "skipped": 0} for name in sensors}
    speeds, yaw_rates = [], []
    msg = msgs.JointState()
    n_steps = int(round((SETTLE_S + seconds) / dt_s))
    next_measurement_s = SETTLE_S
    clean_after_s = SETTLE_S + latency_ms / 1e3  # the first measurement must come from after the settling time
    for step in range(n_steps):
        t = step * dt_s
        if robot.step(t):
            clean_after_s = t + latency_ms / 1e3 + 0.2  # a reset teleports the base: skip what spans it
        t = (step + 1) * dt_s  # state after the step
        stamp_ns = int(round(t * 1e9))
        position, quat = robot.base_pose()
        history.append((stamp_ns, position, quat))
        for compensator, noise, _ in sensors.values():
            robot.joint_state(msg, stamp_ns, noise)
            compensator.on_joint_state(msg)
        if t + 1e-9 < next_measurement_s:
            continue
        next_measurement_s += 1.0 / measurement_rate_hz
        if t < clean_after_s or len(history) <= delay_steps:
            continue
        m_stamp, m_pos, m_quat = history[-1 - delay_steps]
        true_rot = quat_to_matrix(quat)
        true_yaw = yaw_of(true_rot)
        unc_p = float(np.linalg.norm(m_pos - position))
        unc_y = abs(math.remainder(yaw_of(quat_to_matrix(m_quat)) - true_yaw, math.tau))
        d = robot.data
        speeds.append(float(np.linalg.norm(d.qvel[robot.base_dof:robot.base_dof + 2])))
        yaw_rates.append(abs(float((true_rot @ d.qvel[robot.base_dof + 3:robot.base_dof + 6])[2])))
        for name, (compensator, _, stamp_error) in sensors.items():
            err = errors[name]
            predicted, _why = compensator.predict(m_stamp + stamp_error, m_pos, m_quat, stamp_ns)
            err["unc_p"].append(unc_p)
            err["unc_y"].append(unc_y)
            if predicted is None:
                err["skipped"] += 1
                err["cmp_p"].append(unc_p)
                err["cmp_y"].append(unc_y)
                continue
            p, q = predicted
            err["cmp_p"].append(float(np.linalg.norm(p - position)))
            err["cmp_y"].append(abs(math.remainder(yaw_of(quat_to_matrix(q)) - true_yaw, math.tau)))
        if len(history) > 4 * delay_steps + 16:
            del history[: len(history) - 2 * delay_steps - 8]
        if progress is not None and step % 200 == 0:
            progress(t / (SETTLE_S + seconds))
    results = []
    for name, err in errors.items():
        unc = _stats(np.array(err["unc_p"]), np.array(err["unc_y"]))
        cmp_ = _stats(np.array(err["cmp_p"]), np.array(err["cmp_y"]))
        results.append(ScenarioResult(
            scenario=scenario, sensors=name, samples=len(err["unc_p"]), uncompensated=unc, compensated=cmp_,
            ratio_position_mean=cmp_.position_mean_m / unc.position_mean_m,
            ratio_position_p95=cmp_.position_p95_m / unc.position_p95_m,
            ratio_yaw_mean=cmp_.yaw_mean_deg / unc.yaw_mean_deg, ratio_yaw_p95=cmp_.yaw_p95_deg / unc.yaw_p95_deg,
            not_predicted=err["skipped"], base_speed_mean_mps=float(np.mean(speeds)),
            base_yaw_rate_mean_radps=float(np.mean(yaw_rates)), falls=robot.falls,
        ))
    if progress is not None:
        progress(1.0)
    return results


def run_odom_bench(seconds: float = 30.0, latency_ms: float = 140.0, measurement_rate_hz: float = 60.0,
                   seed: int = 0, robot_model: str = "go2_arx5",
                   progress: Callable[[str, float], None] | None = None) -> OdomBenchResult:
    """Both scenarios, ideal and noisy sensors; progress(scenario, fraction done)."""
    import mujoco

    from umi_robots import load_spec

    if not seconds > 0 or not latency_ms > 0 or not measurement_rate_hz > 0:
        raise ValueError("seconds, latency_ms and measurement_rate_hz must be positive")
    spec = load_spec(robot_model)
    result = OdomBenchResult(robot=spec.name, seconds_per_scenario=seconds, latency_ms=latency_ms,
                             measurement_rate_hz=measurement_rate_hz, physics_dt_s=0.0, seed=seed,
                             mujoco_version=mujoco.__version__, machine=f"{platform.node()} ({platform.machine()})")
    for scenario in ("sway", "sway+pushes"):
        report = (lambda f, s=scenario: progress(s, f)) if progress is not None else None
        result.scenarios.extend(_run_scenario(spec, scenario, seconds, latency_ms, measurement_rate_hz, seed, report))
    result.physics_dt_s = float(mujoco.MjModel.from_xml_path(str(spec.scene_path)).opt.timestep)
    return result
