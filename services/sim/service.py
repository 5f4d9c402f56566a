"""The simulator service: the robot interface (joints/state, joints/command, camera/wrist, sim/truth) in simulation.

    services:
      sim:
        run: umi_sim.service:SimService
        params: {backend: mujoco, control_latency_s: 0.02, camera_rate_hz: 20}

Time is counted in physics steps. A JointCommand received at step k becomes the PD target at step
k + round(control_latency_s / dt) (the training's 20 ms control latency); no command for command_timeout_s
after the last one -> damping (kp 0). Before the first command the robot holds its default pose under the spec's
gains, so an idle simulation shows a standing robot.

Real-time mode paces the physics to the wall clock (``realtime_factor`` = target sim seconds per second) and
reports the factor it achieves; lockstep mode steps only on ``sim/step`` queries and stamps messages with
simulated time (epoch at start + sim time), so a test driving it is deterministic.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from umi_core import msgs
from umi_core.clock import now_ns
from umi_core.service import Service, ServiceConfig, Tick
from umi_sim.backend import SETTLE_S, Backend, RobotState, make_backend
from umi_sim.model import RobotModel
from umi_sim.pd import CommandChecker, CommandRejected, PdTargets
from umi_sim.prop import Prop

MAX_STEPS_PER_QUERY = 20_000  # 100 s at 5 ms: one lockstep query may not freeze the service for longer
MAX_CATCH_UP_S = 0.25  # real time: beyond this lag the sim stops catching up (and its real-time factor drops)


class PropConfig(BaseModel):
    """The object of a toss for the wrist camera (umi_sim.prop): where it rests until the gripper closes on it."""

    model_config = ConfigDict(extra="forbid")

    position_m: tuple[float, float, float] = Field(description="its centre in the world (= the sim task frame)")
    quat_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    size_m: float = Field(0.04, gt=0.005, le=0.09, description="the cube's side: the gripper's width on it")
    grasp_radius_m: float = Field(0.04, gt=0.0, le=0.2, description="the TCP this near it when the fingers close")


class SimConfig(ServiceConfig):
    rate_hz: float | None = Field(200.0, description="joints/state, sim/truth and sim/clock per simulated second")
    backend: Literal["mujoco", "warp"] = "mujoco"
    device: str | None = Field(None, description="warp backend: 'cuda:0', 'cpu' (default: a GPU if present)")
    robot_model: str = "go2_arx5"
    # Robot ids this simulator serves (one world each); default: the compose file's robot.
    robots: list[str] | None = None
    lockstep: bool = False
    realtime_factor: float = Field(1.0, gt=0.0, le=100.0)
    control_latency_s: float = Field(0.020, ge=0.0, le=1.0)
    command_timeout_s: float = Field(0.25, gt=0.0)
    settle_s: float = Field(SETTLE_S, ge=0.0, le=120.0, description="physics run at the default pose's PD before "
                            "the clock starts, so that the robot stands settled from t = 0 (Backend.settle)")
    camera_rate_hz: float = Field(20.0, ge=0.0, le=60.0, description="0 = no camera")
    camera_width_px: int = Field(224, ge=16)
    camera_height_px: int = Field(224, ge=16)
    jpeg_quality: int = Field(90, ge=10, le=100)
    prop: PropConfig | None = Field(None, description="an object for the camera to see (each robot its own)")

    @model_validator(mode="after")
    def _rates(self) -> SimConfig:
        if self.rate_hz is None or self.rate_hz <= 0:
            raise ValueError("rate_hz (the joints/state rate) must be positive")
        if self.camera_rate_hz and not 10.0 <= self.camera_rate_hz <= 60.0:
            raise ValueError("camera_rate_hz must be 0 (off) or between 10 and 60")
        return self


class SimRobot:
    """One simulated robot on the bus: its streams, its command queue and its control mode."""

    HOLD, COMMANDED, TIMED_OUT = "hold", "commanded", "timed_out"

    def __init__(self, sim: SimService, robot_id: str, index: int):
        bus = sim.bus
        self.id = robot_id
        self.index = index
        self.spec = sim.model.spec
        self.checker = CommandChecker(self.spec)
        self.state_pub = bus.publisher("joints/state", robot=robot_id)
        self.truth_pub = bus.publisher("sim/truth", robot=robot_id)
        self.clock_pub = bus.publisher("sim/clock", robot=robot_id)
        self.camera_pub = bus.publisher("camera/wrist", robot=robot_id) if sim.cfg.camera_rate_hz else None
        self.pending: collections.deque[tuple[int, PdTargets, float]] = collections.deque()
        self.mode = self.HOLD
        self.last_command_step = -1
        self.gripper_width_m = self.spec.gripper_width_range_m[1]
        p = sim.cfg.prop
        self.prop = None if p is None else Prop(p.position_m, p.quat_wxyz, size_m=p.size_m,
                                                grasp_radius_m=p.grasp_radius_m)
        self.received = self.rejected = self.timeouts = 0
        self._sim = sim
        self._js = msgs.JointState(joint_order_crc32=self.spec.joint_order_crc32)
        self._truth = msgs.SimTruth()
        self._clock = msgs.SimClock(lockstep=sim.cfg.lockstep)
        self.command_age_ms = np.zeros(1000)  # the last 1000 position commands (20 s at 50 Hz)
        self.n_ages = 0
        self.command_sub = bus.subscriber("joints/command", callback=self._on_command, robot=robot_id)
        bus.serve("sim/perturb", self._on_perturb, robot=robot_id)
        if sim.cfg.lockstep:
            bus.serve("sim/step", sim.on_step_query, robot=robot_id)

    def _on_command(self, cmd: msgs.JointCommand) -> None:
        # Zenoh's thread: check and queue only; the simulation thread applies it when its latency has passed.
        self.received += 1
        if not self._sim.cfg.lockstep and cmd.mode == msgs.JointCommand.MODE_POSITION:
            # A controller stamps its command with the joint state it answers (ours does): the age of that stamp
            # on arrival is the control path as the actuator sees it (state measured -> command here).
            age_ms = (now_ns() - cmd.header.stamp_ns) / 1e6
            if 0.0 <= age_ms < 1000.0:
                self.command_age_ms[self.n_ages % len(self.command_age_ms)] = age_ms
                self.n_ages += 1
        try:
            targets = self.checker.targets(cmd)
        except CommandRejected as exc:
            self.rejected += 1
            self._sim.event(f"{self.id}: refused a joint command: {exc}")
            return
        gripper = float(np.clip(cmd.gripper_width_m, *self.spec.gripper_width_range_m))
        self.pending.append((self._sim.step_index + self._sim.latency_steps, targets, gripper))

    def _on_perturb(self, p: msgs.SimPerturbation) -> msgs.SimPerturbationReply:
        with self._sim.lock:
            try:
                self._sim.backend.perturb(self.index, p)
            except ValueError as exc:
                return msgs.SimPerturbationReply(applied=False, error=str(exc), sim_time_s=self._sim.sim_time_s)
            self._sim.event(f"{self.id}: perturbation {p.WhichOneof('kind')} applied")
            return msgs.SimPerturbationReply(applied=True, sim_time_s=self._sim.sim_time_s)

    def next_activation(self) -> int | None:
        return self.pending[0][0] if self.pending else None

    def on_step(self, step: int, backend: Backend, timeout_steps: int) -> None:
        """Apply the commands due at ``step``; switch to damping if commands stopped coming."""
        latest = None
        while self.pending and self.pending[0][0] <= step:
            latest = self.pending.popleft()
        if latest is not None:
            _, targets, self.gripper_width_m = latest
            backend.set_targets(self.index, targets)
            self.last_command_step = step
            if self.mode != self.COMMANDED:
                self._sim.event(f"{self.id}: following joint commands")
            self.mode = self.COMMANDED
        elif self.mode == self.COMMANDED and step - self.last_command_step > timeout_steps:
            backend.set_targets(self.index, PdTargets.damping(self.spec))
            self.mode = self.TIMED_OUT
            self.timeouts += 1
            self._sim.event(f"{self.id}: no joint command for {self._sim.cfg.command_timeout_s:g} s: damping")

    def move_prop(self, s: RobotState) -> None:
        """The prop after this state (umi_sim.prop: the TCP and the gripper width decide); its changes are events."""
        if self.prop is None:
            return
        ev = self.prop.update(s.sim_time_s, s.tcp_pos_m, s.tcp_quat_wxyz, self.gripper_width_m)
        if ev is not None:
            self._sim.event(f"{self.id}: prop {ev.name} at {ev.t_s:.2f} s"
                            + (f", {ev.speed_mps:.2f} m/s" if ev.name == "released" else ""))

    def publish(self, s: RobotState, stamp_ns: int, step: int, rtf: float) -> None:
        js = self._js
        js.position_rad[:] = s.q_rad
        js.velocity_radps[:] = s.dq_radps
        js.effort_nm[:] = s.tau_nm
        _set_quat(js.imu.orientation, s.imu_quat_wxyz)
        _set_vec(js.imu.angular_velocity_radps, s.imu_gyro_radps)
        _set_vec(js.imu.linear_acceleration_mps2, s.imu_acc_mps2)
        js.foot_contact[:] = s.foot_contact.tolist()
        js.foot_force_n[:] = s.foot_force_n
        js.gripper_width_m = self.gripper_width_m
        self.state_pub.publish(js, stamp_ns=stamp_ns)

        t = self._truth
        t.sim_time_s = s.sim_time_s
        _set_vec(t.base_in_world.position_m, s.base_pos_m)
        _set_quat(t.base_in_world.orientation, s.base_quat_wxyz)
        _set_vec(t.base_twist.linear_mps, s.base_lin_vel_body_mps)
        _set_vec(t.base_twist.angular_radps, s.base_ang_vel_body_radps)
        _set_vec(t.tcp_in_world.position_m, s.tcp_pos_m)
        _set_quat(t.tcp_in_world.orientation, s.tcp_quat_wxyz)
        t.foot_contact[:] = s.foot_contact.tolist()
        t.non_foot_contacts[:] = s.non_foot_contacts
        self.truth_pub.publish(t, stamp_ns=stamp_ns)

        c = self._clock
        c.sim_time_s, c.step, c.realtime_factor = s.sim_time_s, step, rtf
        self.clock_pub.publish(c, stamp_ns=stamp_ns)


def _set_vec(v: msgs.Vector3, a: np.ndarray) -> None:
    v.x, v.y, v.z = float(a[0]), float(a[1]), float(a[2])


def _set_quat(q: msgs.Quaternion, a: np.ndarray) -> None:
    q.w, q.x, q.y, q.z = float(a[0]), float(a[1]), float(a[2]), float(a[3])


class SimService(Service):
    Config = SimConfig
    cfg: SimConfig

    def setup(self) -> None:
        from umi_robots import load_spec

        cfg = self.cfg
        self.model = RobotModel(load_spec(cfg.robot_model))
        robot_ids = cfg.robots or [self.bus.robot]
        if len(set(robot_ids)) != len(robot_ids):
            raise ValueError(f"robot ids must be unique, got {robot_ids}")
        self.backend = make_backend(cfg.backend, self.model, n_robots=len(robot_ids), device=cfg.device)
        self.backend.settle(cfg.settle_s)
        dt = self.backend.dt_s
        self.lock = threading.RLock()  # physics vs perturbation / lockstep queries
        self.step_index = 0
        self.sim_time_s = 0.0
        self.latency_steps = round(cfg.control_latency_s / dt)
        self.timeout_steps = max(1, round(cfg.command_timeout_s / dt))
        self.publish_every = max(1, round(1.0 / (cfg.rate_hz * dt)))
        self.camera_every = max(1, round(1.0 / (cfg.camera_rate_hz * dt))) if cfg.camera_rate_hz else 0
        self._epoch_ns = now_ns()
        self._wall_start_s = time.monotonic()
        self._rtf = 0.0
        self._rtf_window: collections.deque[tuple[float, float]] = collections.deque(maxlen=400)
        self.camera = None
        self.robots: list[SimRobot] = []
        if cfg.prop is not None:
            if self.model.prop_mocap_id < 0:
                raise ValueError(f"params.prop: the scene of {cfg.robot_model} has no prop body to place "
                                 "(robots/<model>/scene.xml); remove params.prop or add the body")
            self.model.mj.geom_size[self.model.prop_geom_id] = cfg.prop.size_m / 2
        if cfg.camera_rate_hz:
            from umi_sim.camera import WristCamera

            self.camera = WristCamera(self.model, cfg.camera_width_px, cfg.camera_height_px, cfg.jpeg_quality,
                                      publish=lambda i, img: self.robots[i].camera_pub.publish(img),
                                      n_robots=len(robot_ids), blocking=cfg.lockstep)
        # Last: their subscribers and queryables may be called at once.
        self.robots = [SimRobot(self, rid, i) for i, rid in enumerate(robot_ids)]
        self._publish_all()
        if cfg.lockstep:
            self.cfg.rate_hz = None  # the runtime's loop is not used: sim/step queries drive the simulation
        self.log.info("simulating %s on %s (%d robot%s: %s), dt %.1f ms, %s", cfg.robot_model, self.backend.name,
                      len(self.robots), "" if len(self.robots) == 1 else "s", ", ".join(robot_ids), dt * 1e3,
                      "lockstep" if cfg.lockstep else f"real time x{cfg.realtime_factor:g}")

    # --- stepping ---------------------------------------------------------------------------------------------
    def advance(self, n_steps: int) -> None:
        """n physics steps, applying commands when due and publishing at the configured rates (holds the lock)."""
        with self.lock:
            target = self.step_index + n_steps
            while self.step_index < target:
                k = self.step_index
                nxt = min(target, (k // self.publish_every + 1) * self.publish_every)
                if self.camera_every:
                    nxt = min(nxt, (k // self.camera_every + 1) * self.camera_every)
                for r in self.robots:
                    a = r.next_activation()
                    if a is not None and a > k:
                        nxt = min(nxt, a)
                self.backend.step(nxt - k)
                self.step_index = nxt
                self.sim_time_s = nxt * self.backend.dt_s
                for r in self.robots:
                    r.on_step(nxt, self.backend, self.timeout_steps)
                if nxt % self.publish_every == 0:
                    self._publish_all()
                if self.camera is not None and nxt % self.camera_every == 0:
                    stamp = self._stamp_ns()
                    for r in self.robots:
                        prop = None if r.prop is None else (r.prop.pos_m, r.prop.quat_wxyz)
                        self.camera.submit(r.index, self.backend.qpos(r.index), stamp, prop)

    def _stamp_ns(self) -> int:
        # Lockstep: simulated time on an epoch fixed at start (deterministic); real time: the wall clock.
        if self.cfg.lockstep:
            return self._epoch_ns + round(self.sim_time_s * 1e9)
        return now_ns()

    def _publish_all(self) -> None:
        stamp = self._stamp_ns()
        for r in self.robots:
            s = self.backend.state(r.index)
            r.publish(s, stamp, self.step_index, self._rtf)
            r.move_prop(s)

    def step(self, tick: Tick) -> None:
        """Real-time mode: catch the simulation up with the wall clock (times the real-time factor)."""
        wall_s = time.monotonic() - self._wall_start_s
        due = math.floor(wall_s * self.cfg.realtime_factor / self.backend.dt_s)
        lag = due - self.step_index
        max_lag = round(MAX_CATCH_UP_S * self.cfg.realtime_factor / self.backend.dt_s)
        if lag > max_lag:  # too far behind: give up the lost time instead of running flat out to recover it
            self._wall_start_s += (lag - max_lag) * self.backend.dt_s / self.cfg.realtime_factor
            lag = max_lag
        if lag > 0:
            self.advance(lag)
        now = time.monotonic()
        self._rtf_window.append((now, self.sim_time_s))
        while self._rtf_window and self._rtf_window[0][0] < now - 1.0:
            self._rtf_window.popleft()
        (t0, s0), (t1, s1) = self._rtf_window[0], self._rtf_window[-1]
        self._rtf = (s1 - s0) / (t1 - t0) if t1 > t0 else self._rtf

    def on_step_query(self, req: msgs.SimStepRequest) -> msgs.SimClock:
        if not 1 <= req.steps <= MAX_STEPS_PER_QUERY:
            raise ValueError(f"steps must be 1-{MAX_STEPS_PER_QUERY}, got {req.steps}")
        self.advance(req.steps)
        return msgs.SimClock(sim_time_s=self.sim_time_s, step=self.step_index, lockstep=True)

    # --- status -----------------------------------------------------------------------------------------------
    def metrics(self) -> dict[str, float]:
        out = {
            "sim_time_s": self.sim_time_s,
            "realtime_factor": self._rtf,
            "robots": len(self.robots),
            "commands_received": sum(r.received for r in self.robots),
            "commands_rejected": sum(r.rejected for r in self.robots),
            "command_values_clipped": sum(r.checker.clipped_values for r in self.robots),
            "command_timeouts": sum(r.timeouts for r in self.robots),
        }
        ages = [r.command_age_ms[:min(r.n_ages, len(r.command_age_ms))] for r in self.robots if r.n_ages]
        if ages:
            a = np.concatenate(ages)
            out["command_age_p50_ms"], out["command_age_p99_ms"] = (float(v) for v in np.percentile(a, [50, 99]))
        if self.camera is not None:
            out["camera_frames"] = self.camera.frames
            out["camera_render_ms"] = self.camera.render_ms
        return out

    def teardown(self) -> None:
        if getattr(self, "camera", None) is not None:
            self.camera.close()
