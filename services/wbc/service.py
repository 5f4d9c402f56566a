"""The whole-body controller service: 50 Hz task-frame tracking of ``ee/trajectory`` on the robot.

Compose entry::

    wbc:
      host: robot
      run: umi_wbc.service:WbcService
      params: {controller: default, smoothing_s: 0.1}

Subscribes ``joints/state``, ``odom/pose``, ``ee/trajectory``; publishes ``joints/command`` and ``ee/state``.
By default it steps on every 4th joint state (200 Hz -> 50 Hz; with none for 1.5 periods it steps anyway, to see
the staleness), and stamps each command with the joint state's stamp, so a receiver measures the control path.

Modes (the status's ``mode`` metric; every change is an event):

    DAMP --(joint states arrive)--> STAND_UP --(stand_up_s)--> STAND --(trajectory starting near the TCP)--> TRACK
    DAMP --(joint states arrive, every joint within standing_within_rad of the default pose)--> STAND
    TRACK --(the trajectory ended: no chunk came in time)--> HOLD: the controller keeps the TCP at the last target
    TRACK --(the followed policy server is lost: token gone or no chunk for policy_timeout_s)--> HOLD where the
          target is, then the fallback server (fallback_policy) is followed if it is alive (umi_wbc.policy_select)
    TRACK, HOLD --(stale odometry or joint states, a non-finite action)--> STAND holding the last joint targets
    STAND --(after a stall: the inputs fresh again within resume_within_s, if set)--> HOLD where the TCP is
    STAND, HOLD --(a new trajectory starting near the TCP)--> TRACK
    any mode --(inputs stale longer than damp_after_s)--> DAMP

STAND and STAND_UP are a joint-space PD towards the default pose, or after tracking the last joint targets (the
executor runs it at its own rate), so they need neither the policy nor the odometry. The gripper follows the
trajectory's width while tracking and otherwise keeps its last width (at start-up the measured one). TRACK and
HOLD run the exported controller on the shared observation: HOLD is tracking a target that no longer moves, so
the legs keep balancing while the arm holds (a policy that dies mid-trajectory leaves the TCP where it was).
Safety: a trajectory is refused (and the robot holds) if a target lies more than ``max_target_distance_m`` from
the current TCP, or its first target is farther than ``start_max_error_m`` / ``start_max_error_rad`` when
tracking would start; relative targets are clipped per axis to ``max_relative_target_m``; every command is
finite and within the joint ranges, or it is not sent (the executor's command timeout then damps).
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

from umi_core import msgs
from umi_core.clock import now_ns
from umi_core.compose import ComposeError
from umi_core.service import Service, ServiceConfig, Tick
from umi_odom.compensation import CompensationConfig, Compensator
from umi_robots import load_spec
from umi_traj.rotations import quat_angle
from umi_wbc.controller import DEFAULT_CONTROLLER_DIR, load_controller
from umi_wbc.obs import LayoutMismatch
from umi_wbc.policy_select import PolicySelector
from umi_wbc.runtime import NonFiniteAction, StepInput, WbcRuntime, mat_to_quat_np, se3_from_pose
from umi_wbc.trajectory_buffer import TrajectoryBuffer, TrajectoryRejected, validate

MODES = ("DAMP", "STAND_UP", "STAND", "TRACK", "HOLD")
CONTROLLED = ("TRACK", "HOLD")  # the modes that run the controller (and need fresh odometry)
Mode = msgs.JointCommand.Mode


class WbcService(Service):
    class Config(ServiceConfig):
        rate_hz: float = 50.0
        controller: str = Field("default", description="exported controller directory, or 'default' (the "
                                "committed one, umi_wbc.controller.DEFAULT_CONTROLLER_DIR)")
        robot_model: str = "go2_arx5"
        smoothing_s: float = Field(0.1, ge=0.0, description="a new chunk is blended in over this time")
        stand_up_s: float = Field(2.0, gt=0.0)
        # A robot already standing (the simulator holds the default pose until the first command; a robot handed
        # over standing) is not stood up again from where it sags: a first target at the sagged pose drops it by
        # the PD's own sag once more, and the feet slide (measured: the TCP 14 cm lower, then 3 cm ahead and
        # lower than before, docs/wbc_service.md, "Start-up"). Lying damped (3 s of damping from standing, the
        # MuJoCo backend), the calves are 0.9-1.0 rad from the default pose.
        standing_within_rad: float = Field(0.3, ge=0.0, description="at start-up, every joint within this of "
                                           "the default pose: STAND at once, no STAND_UP")
        start_max_error_m: float = 0.1
        start_max_error_rad: float = 0.5
        max_target_distance_m: float = 0.5
        max_relative_target_m: tuple[float, float, float] = (0.5, 0.5, 0.5)
        state_timeout_s: float = 0.05
        odom_timeout_s: float = 0.2
        damp_after_s: float = 1.0
        # Off by default until it is measured to help: a starved CI run fell with it on (86c8e22) and, later,
        # with it off (85e4918): the load, not the resume (docs/wbc_service.md).
        resume_within_s: float = Field(0.0, ge=0.0, description="inputs stale while tracking for no longer than "
                                       "this: when they are fresh again the controller takes over (HOLD where the "
                                       "TCP is); 0 = stand until the next trajectory")
        policy_id: str = Field("", description="follow this policy server only ('' = any); `umi policy use` "
                               "changes it while running")
        fallback_policy: str | None = Field(None, description="when the followed server is lost, follow this one")
        policy_timeout_s: float = Field(1.0, gt=0.0, description="no chunk of the followed server for this long: "
                                        "it is lost (the WBC holds)")
        trigger: Literal["joints/state", "clock"] = Field(
            "joints/state", description="step on every state_decimation-th joint state (fresh state, as in "
            "training, where the policy acts right after a physics step), or on this process's own clock")
        state_decimation: int = Field(4, ge=1, description="joint states per control step (200 Hz / 50 Hz)")
        warm_up_lead_s: float = Field(0.002, ge=0.0, description="with the joint-state trigger: this long before "
                                      "the next one is due, run the step's kinematics, network and preview "
                                      "sampling on the last inputs (results unused), so the step finds them in "
                                      "the caches; 0 = off")
        pose_compensation: CompensationConfig = Field(
            default_factory=lambda: CompensationConfig(enabled=True), description="forward-integrate odom/pose "
            "from its stamp to the age the controller was trained with (its pose_latency_s), with the joint "
            "states' leg kinematics and gyro (umi_odom.compensation): for odometry that arrives later than in "
            "training. On by default; its robot_model is the WBC's unless given")

    cfg: Config

    def setup(self) -> None:
        cfg = self.cfg
        try:
            self.spec = load_spec(cfg.robot_model)
        except ValueError as exc:
            raise ComposeError(f"services.{self.name}.params.robot_model: {exc}") from None
        comp = cfg.pose_compensation
        # The compensator gets the WBC's robot (self.spec); its own robot_model (the odometry service's way to
        # name one) may only repeat it.
        if comp.enabled and "robot_model" in comp.model_fields_set and comp.robot_model != cfg.robot_model:
            raise ComposeError(f"services.{self.name}.params.pose_compensation.robot_model: "
                               f"{comp.robot_model!r} is not this WBC's robot_model "
                               f"{cfg.robot_model!r}: leave them equal (the compensation uses the WBC's robot)")
        path = DEFAULT_CONTROLLER_DIR if cfg.controller == "default" else Path(cfg.controller)
        try:
            controller = load_controller(path, self.spec)
        except (FileNotFoundError, LayoutMismatch) as exc:
            raise ComposeError(f"services.{self.name}.params.controller: {exc}") from None
        self.rt = WbcRuntime(controller, self.spec)
        self.target_times_s = np.asarray(controller.layout.target_times_s)
        self._now_i = int(np.argmin(np.abs(self.target_times_s)))  # the preview target due now
        self._max_rel_m = np.asarray(cfg.max_relative_target_m)
        self.kp = np.asarray(controller.metadata["kp"])
        self.kd = np.asarray(controller.metadata["kd"])
        self.buffer = TrajectoryBuffer(cfg.smoothing_s)
        self._lock = threading.Lock()  # trajectories arrive on Zenoh's thread, the loop reads the buffer
        self.selector = PolicySelector(self.bus, cfg.policy_id, cfg.fallback_policy, cfg.policy_timeout_s,
                                       on_event=self.event)
        self.bus.serve("wbc/policy", self.selector.request)
        self._pending: msgs.EETrajectory | None = None
        self.mode = "DAMP"
        self._mode_since_s = 0.0
        self._stand_from_q: np.ndarray | None = None
        self._hold_q: np.ndarray | None = None  # the last tracking targets: STAND after TRACK holds the TCP there
        # The gripper moves only when a trajectory commands it: from the first joint state on, the commands
        # keep the width measured then (the robot wakes up holding what it holds); after tracking, the last
        # commanded one (a robot that stops tracking, or damps, does not drop what it carries). Before any
        # joint state, closed.
        self._hold_width_m: float | None = None
        self._stale_since_s: float | None = None
        self._stalled_at_s: float | None = None  # when a stall of TRACK or HOLD made it STAND: resumable
        self.counts = {"commands": 0, "trajectories": 0, "rejected_trajectories": 0, "stale_state": 0,
                       "stale_odom": 0, "non_finite_actions": 0, "wrong_joint_order": 0,
                       "poses_compensated": 0, "poses_not_compensated": 0, "warm_ups": 0, "warm_up_errors": 0}
        self.last_pos_err_m = float("nan")
        # The WBC's part of the control path, per tracking step, the last 500 (10 s): the trigger's wake-up
        # (joint state handed over by Zenoh's thread -> this step begins), this step's work until the command
        # is sent, and the controller's compute (observation + network) within it.
        self._wake_us, self._to_send_us, self._step_us = np.zeros(500), np.zeros(500), np.zeros(500)
        self._n_steps = 0
        self._trigger_ns = self._step_start_ns = self._sent_ns = 0
        self.cmd_pub = self.bus.publisher("joints/command")
        self.ee_pub = self.bus.publisher("ee/state")
        n = self.spec.n_joints
        self._cmd = msgs.JointCommand(joint_order_crc32=self.spec.joint_order_crc32, velocity_radps=[0.0] * n)
        self._sent_kp = self._sent_kd = None  # the gains last written into self._cmd (the arrays themselves)
        self._no_kp, self._damping_kd = np.zeros(n), np.asarray(self.spec.damping_kd, dtype=np.float64)
        self._ee = msgs.EEState()
        # The pose the controller was trained on was this old; compensation brings a later one back to it.
        self._trained_pose_age_ns = int(float(controller.metadata.get("pose_latency_s", 0.0)) * 1e9)
        self.compensator = Compensator(self.spec, comp) if comp.enabled else None
        self._states_seen = 0
        self._deferred_state: msgs.JointState | None = None  # the triggering state, its kinematics not yet run
        self._comp_lock = threading.Lock()  # the compensator sees the joint states in order, from either thread
        if cfg.trigger == "joints/state":
            self.trigger = threading.Event()
            self.prepare_lead_s = cfg.warm_up_lead_s
            self.state_sub = self.bus.subscriber("joints/state", self._on_state)
        else:
            self.state_sub = self.bus.subscriber(
                "joints/state", None if self.compensator is None else self.compensator.on_joint_state)
        self._state_stamp_ns = 0  # commands are stamped with the joint state they answer (control-path latency)
        self.odom_sub = self.bus.subscriber("odom/pose")
        self.bus.subscriber("ee/trajectory", self._on_trajectory)

    # --- inputs ----------------------------------------------------------------------------------------------
    def _on_state(self, msg: msgs.JointState) -> None:
        self._states_seen += 1
        triggers = self._states_seen % self.cfg.state_decimation == 0
        if triggers:
            self._trigger_ns = time.perf_counter_ns()
            self.trigger.set()
        if self.compensator is None:
            return
        with self._comp_lock:
            self._run_deferred_state()
            if triggers:
                # Its kinematics (~70 us hot) would hold the GIL while the step wakes: they run after the step's
                # command (or before the next state, if that comes first). The step's pose prediction, aimed at
                # the trained pose age (10 ms), needs the states up to the one before (5 ms old).
                self._deferred_state = msg
            else:
                self.compensator.on_joint_state(msg)

    def _run_deferred_state(self) -> None:
        """The held-back triggering state into the compensator (the caller holds _comp_lock)."""
        msg, self._deferred_state = self._deferred_state, None
        if msg is not None:
            self.compensator.on_joint_state(msg)

    def _on_trajectory(self, msg: msgs.EETrajectory) -> None:
        if not self.selector.accept(msg.policy_id):
            return
        with self._lock:
            self._pending = msg

    def _local_stamp_ns(self, header: msgs.Header) -> int:
        """The header's stamp on this host's clock (corrected by the estimated offset of the sender's)."""
        host = header.host
        return header.stamp_ns - (0 if host == self.bus.host else self.bus.clock.offset_ns(host))

    def _set_mode(self, mode: str, now_s: float, why: str) -> None:
        if mode != self.mode:
            self.event(f"{self.mode} -> {mode}: {why}")
            if mode in CONTROLLED and self.mode not in CONTROLLED:
                self.rt.reset()  # the controller's action history starts fresh (HOLD <-> TRACK keeps it)
            self.mode = mode
            self._stalled_at_s = None
            self._mode_since_s = now_s

    # --- the loop --------------------------------------------------------------------------------------------
    def step(self, tick: Tick) -> None:
        self._step_start_ns = time.perf_counter_ns()
        cfg = self.cfg
        now = now_ns()
        now_s = now * 1e-9
        # Each input read once: the staleness checks and the step use the same messages (Zenoh's thread may
        # replace them meanwhile), and the pose's stamp serves the check and the compensation.
        js, od = self.state_sub.latest, self.odom_sub.latest
        state_ok = js is not None and (now - self._local_stamp_ns(js.header)) * 1e-9 <= cfg.state_timeout_s
        od_stamp_ns = None if od is None else self._local_stamp_ns(od.header)
        odom_ok = od_stamp_ns is not None and (now - od_stamp_ns) * 1e-9 <= cfg.odom_timeout_s
        if js is not None and js.joint_order_crc32 not in (0, self.spec.joint_order_crc32):
            self.counts["wrong_joint_order"] += 1
            self.event("joints/state has another joint order (CRC): not used")
            state_ok = False
        if not state_ok or (self.mode in CONTROLLED and not odom_ok):
            self.counts["stale_state" if not state_ok else "stale_odom"] += 1
            self._stale_since_s = self._stale_since_s or now_s
        else:
            self._stale_since_s = None
        if self._stale_since_s is not None and now_s - self._stale_since_s > cfg.damp_after_s:
            self._set_mode("DAMP", now_s, "inputs stale for longer than damp_after_s")
            self._hold_q = None
            self._send_damping()
            return
        if js is None:
            self._send_damping()
            return
        if self._hold_width_m is None:
            self._hold_width_m = float(js.gripper_width_m)
        q = np.asarray(js.position_rad)
        self._state_stamp_ns = js.header.stamp_ns
        if self.mode == "DAMP" and state_ok:
            off_rad = float(np.abs(q - self.rt.default_q).max())
            if off_rad <= cfg.standing_within_rad:
                self._set_mode("STAND", now_s, f"joint states arrived: standing already (every joint within "
                               f"{off_rad:.2f} rad of the default pose)")
            else:
                self._stand_from_q = q.copy()
                self._set_mode("STAND_UP", now_s, "joint states arrived")
        if self.mode in CONTROLLED and not (state_ok and odom_ok):
            self._set_mode("STAND", now_s, "stale " + ("joint states" if not state_ok else "odometry"))
            self._stalled_at_s = now_s
        base = None if od is None else self._base_in_task(od, od_stamp_ns, now)
        tcp = self.rt.tcp_in_task(q, base) if base is not None else None  # once per step: ee/state, checks, obs
        if self._stalled_at_s is not None and state_ok and odom_ok and tcp is not None:
            self._resume_after_stall(tcp, now_s, now_s - self._stalled_at_s)
        if self.mode == "TRACK" and (why := self.selector.lost()) is not None:
            # Hold where the target is now (not at the end of the last chunk: that may be a second away).
            pos, quat, width = self.buffer.sample([now_s])
            self.buffer.hold(now_s, pos[0], quat[0], float(width[0]))
            fallback = self.selector.fail_over()
            self._set_mode("HOLD", now_s, why + (f"; failover: following {fallback}" if fallback else ""))
        if self.mode == "TRACK" and self.buffer.end_s < now_s:
            pos, quat, width = self.buffer.sample([self.buffer.end_s])
            self.buffer.hold(now_s, pos[0], quat[0], float(width[0]))
            self._set_mode("HOLD", now_s, "the trajectory ended: holding its last target")
        if self.mode in CONTROLLED:
            self._track(js, q, base, tcp, now_s)
        elif self.mode in ("STAND_UP", "STAND"):
            self._stand(now_s)
        else:
            self._send_damping()
        if tcp is not None and state_ok:
            self._publish_ee(tcp, js.gripper_width_m)  # after the command: not on the control path
        # A chunk that came since the last step is checked and blended in after the command, and followed from the
        # next step on (20 ms later; its waypoints are absolute-time): its parsing and blending take ~0.3 ms hot,
        # several times that in the stack, and at 10 Hz they fell on every fifth step's control path.
        self._take_trajectory(tcp, now_s, odom_ok and state_ok)
        if self.compensator is not None:
            with self._comp_lock:
                self._run_deferred_state()

    def prepare_step(self) -> None:
        # Measured in the stack (docs/wbc_service.md, "Warming up before the trigger"): the network ran ~2x faster
        # right after a first run than after the wait between steps. On the latest joint state: any one will do.
        js = self.state_sub.latest
        if self.mode in CONTROLLED and js is not None and not self.buffer.empty:
            try:
                self.rt.warm_up(np.asarray(js.position_rad))
                self.buffer.sample_rotations(now_ns() * 1e-9 + self.prepare_lead_s + self.target_times_s)
                self.counts["warm_ups"] += 1
            except Exception:  # only a warm-up: counted, and the step runs (and reports) whatever is wrong
                self.counts["warm_up_errors"] += 1

    def _resume_after_stall(self, tcp: np.ndarray, now_s: float, stale_for_s: float) -> None:
        """The inputs are fresh again after a stall that stopped tracking (a starved process, a late network): if
        it was short, the controller balances again, holding the TCP where it is now (not where the old target
        went meanwhile); the next trajectory that starts near it is tracked. A longer stall stands on."""
        self._stalled_at_s = None
        if stale_for_s > self.cfg.resume_within_s:
            return
        self.buffer = TrajectoryBuffer(self.cfg.smoothing_s)
        self.buffer.hold(now_s, tcp[:3, 3], mat_to_quat_np(tcp[:3, :3]), self._gripper_hold_m())
        self._set_mode("HOLD", now_s, f"inputs fresh again after {stale_for_s:.2f} s: holding the TCP where it is")

    def _base_in_task(self, od: msgs.BasePose, stamp: int, now: int) -> np.ndarray:
        """The base in the task frame from ``od`` (stamped ``stamp`` on this host's clock), compensated to the
        controller's trained pose age where it is older."""
        p, o = od.base_in_task.position_m, od.base_in_task.orientation
        if self.compensator is not None:
            # The joint states' stamps are compared with this one directly, as in the odometry service: the WBC
            # runs on the robot's computer with the gateway (or beside the simulator), one clock.
            if now - stamp > self._trained_pose_age_ns:
                predicted, _why = self.compensator.predict(stamp, (p.x, p.y, p.z), (o.w, o.x, o.y, o.z),
                                                           now - self._trained_pose_age_ns)
                if predicted is not None:
                    self.counts["poses_compensated"] += 1
                    pos, quat = predicted
                    return se3_from_pose(*quat, *pos)
                self.counts["poses_not_compensated"] += 1  # the reason is in the compensator's counts
        return se3_from_pose(o.w, o.x, o.y, o.z, p.x, p.y, p.z)

    def _take_trajectory(self, tcp, now_s: float, inputs_ok: bool) -> None:
        with self._lock:
            msg, self._pending = self._pending, None
        if msg is None:
            return
        self.counts["trajectories"] += 1
        try:
            if not inputs_ok or tcp is None:
                raise TrajectoryRejected("no fresh joint states and odometry to place it against")
            wps = msg.waypoints
            chunk = validate([w.time_ns * 1e-9 for w in wps],
                             [(w.tcp_in_task.position_m.x, w.tcp_in_task.position_m.y, w.tcp_in_task.position_m.z)
                              for w in wps],
                             [(w.tcp_in_task.orientation.w, w.tcp_in_task.orientation.x, w.tcp_in_task.orientation.y,
                               w.tcp_in_task.orientation.z) for w in wps],
                             [w.gripper_width_m for w in wps])
            dist = np.linalg.norm(chunk.pos_m - tcp[:3, 3], axis=-1).max()
            if dist > self.cfg.max_target_distance_m:
                raise TrajectoryRejected(f"a target lies {dist:.2f} m from the TCP (limit "
                                         f"{self.cfg.max_target_distance_m} m)")
            if self.mode != "TRACK":
                if self.mode not in ("STAND", "HOLD"):
                    raise TrajectoryRejected(f"the robot is in {self.mode}, not standing")
                self.buffer = TrajectoryBuffer(self.cfg.smoothing_s)
                self.buffer.replace(chunk, now_s)
                pos, quat, _ = self.buffer.sample([now_s])
                e_pos = float(np.linalg.norm(pos[0] - tcp[:3, 3]))
                e_orn = float(quat_angle(quat[0], mat_to_quat_np(tcp[:3, :3])))
                if e_pos > self.cfg.start_max_error_m or e_orn > self.cfg.start_max_error_rad:
                    raise TrajectoryRejected(f"it starts {e_pos:.3f} m / {e_orn:.2f} rad from the TCP (start limits "
                                             f"{self.cfg.start_max_error_m} m / {self.cfg.start_max_error_rad} rad)")
                self._set_mode("TRACK", now_s, f"trajectory {msg.generation} of {msg.policy_id or 'a policy'}")
            else:
                self.buffer.replace(chunk, now_s)
        except TrajectoryRejected as exc:
            self.counts["rejected_trajectories"] += 1
            self.event(f"trajectory refused: {exc}")

    def _track(self, js, q, base, tcp, now_s: float) -> None:
        # Every numpy call here costs microseconds on the robot's core (docs/wbc_service.md, "the WBC side"): the
        # targets come as matrices from the buffer and are assembled in place.
        pos, rot, width = self.buffer.sample_rotations(now_s + self.target_times_s)
        # Clip each target's offset from the TCP per axis (task frame): a far target cannot yank the arm.
        lim, tcp_pos = self._max_rel_m, tcp[:3, 3]
        pos = tcp_pos + np.minimum(np.maximum(pos - tcp_pos, -lim), lim)
        targets = np.zeros((len(pos), 4, 4))
        targets[:, :3, :3], targets[:, :3, 3], targets[:, 3, 3] = rot, pos, 1.0
        x = StepInput(q_rad=q, dq_radps=np.asarray(js.velocity_radps),
                      gyro_radps=np.array([js.imu.angular_velocity_radps.x, js.imu.angular_velocity_radps.y,
                                           js.imu.angular_velocity_radps.z]),
                      base_in_task=base, targets_in_task=targets, tcp_in_task=tcp)
        now_i = self._now_i
        self.last_pos_err_m = float(np.linalg.norm(tcp_pos - pos[now_i]))
        try:
            t0 = time.perf_counter_ns()
            q_target = self.rt.step(x)
            compute_ns = time.perf_counter_ns() - t0
        except NonFiniteAction as exc:
            self.counts["non_finite_actions"] += 1
            self._set_mode("STAND", now_s, str(exc))
            return
        self._hold_q, self._hold_width_m = q_target, float(width[now_i])
        self._send(Mode.MODE_POSITION, q_target, self.kp, self.kd, self._hold_width_m)
        k = self._n_steps % len(self._step_us)
        self._step_us[k] = compute_ns / 1e3
        self._to_send_us[k] = (self._sent_ns - self._step_start_ns) / 1e3
        # A step the trigger did not start (an overrun of the expected rate) has no wake-up to time.
        self._wake_us[k] = ((self._step_start_ns - self._trigger_ns) / 1e3
                            if 0 < self._step_start_ns - self._trigger_ns < 20_000_000 else np.nan)
        self._n_steps += 1

    def _stand(self, now_s: float) -> None:
        """PD towards the default pose (STAND_UP interpolates from where the joints were), or, after tracking,
        holding the last tracking targets: the TCP stays at its last target and the legs stand."""
        default = self.rt.default_q if self._hold_q is None else self._hold_q
        if self.mode == "STAND_UP":
            a = min(1.0, (now_s - self._mode_since_s) / self.cfg.stand_up_s)
            target = (1 - a) * self._stand_from_q + a * default
            if a >= 1.0:
                self._set_mode("STAND", now_s, "stood up")
        else:
            target = default
        self._send(Mode.MODE_POSITION, np.clip(target, self.rt.q_lo, self.rt.q_hi), self.kp, self.kd,
                   self._gripper_hold_m())

    def _gripper_hold_m(self) -> float:
        return 0.0 if self._hold_width_m is None else self._hold_width_m

    def _send_damping(self) -> None:
        # kp = 0 makes the position irrelevant to the executor; it is still a valid one (every command field is).
        self._send(Mode.MODE_DAMPING, self.rt.default_q, self._no_kp, self._damping_kd, self._gripper_hold_m())

    def _send(self, mode, q_target, kp, kd, width: float) -> None:
        if not (np.isfinite(q_target).all() and np.isfinite(kp).all() and np.isfinite(kd).all()):
            self.counts["non_finite_actions"] += 1  # nothing non-finite leaves; the executor's timeout damps
            return
        c = self._cmd
        c.mode = mode
        c.position_rad[:] = q_target.tolist()  # a list converts into the message 2-3x faster than an array
        if kp is not self._sent_kp or kd is not self._sent_kd:  # the gains change with the mode, not per step
            c.kp[:], c.kd[:] = kp.tolist(), kd.tolist()
            self._sent_kp, self._sent_kd = kp, kd
        c.gripper_width_m = float(np.clip(width, *self.spec.gripper_width_range_m))
        self._sent_ns = time.perf_counter_ns()  # the command is complete: what follows is the send itself
        self.cmd_pub.publish(c, stamp_ns=self._state_stamp_ns or now_ns())
        self.counts["commands"] += 1

    def _publish_ee(self, tcp: np.ndarray, width: float) -> None:
        e = self._ee
        quat = mat_to_quat_np(tcp[:3, :3])
        p, o = e.tcp_in_task.position_m, e.tcp_in_task.orientation
        p.x, p.y, p.z = tcp[:3, 3]
        o.w, o.x, o.y, o.z = quat
        e.gripper_width_m = width
        e.following_policy_id = self.selector.selected
        self.ee_pub.publish(e, stamp_ns=now_ns())

    def metrics(self) -> dict[str, float]:
        out = {"mode": float(MODES.index(self.mode)), **{k: float(v) for k, v in self.counts.items()}}
        if np.isfinite(self.last_pos_err_m):  # only once tracking has run (a status carries no NaN)
            out["pos_err_m"] = self.last_pos_err_m
        if self._n_steps:  # in the running service, while tracking
            n = min(self._n_steps, len(self._step_us))
            for name, a in (("step", self._step_us[:n]), ("to_send", self._to_send_us[:n]),
                            ("wake", self._wake_us[:n][np.isfinite(self._wake_us[:n])])):
                if len(a):
                    out[f"{name}_p50_us"], out[f"{name}_p99_us"] = (float(v) for v in np.percentile(a, [50, 99]))
            lat = self.state_sub.stats.snapshot()  # the joint state's delivery: its send -> our callback
            if lat.received and np.isfinite(lat.latency_p50_ms):
                out["state_delivery_p50_us"] = lat.latency_p50_ms * 1e3
                out["state_delivery_p99_us"] = lat.latency_p99_ms * 1e3
        if self.compensator is not None:
            out.update({k: float(v) for k, v in self.compensator.metrics().items()})
        sel = self.selector
        out.update(policy_losses=float(sel.losses), policy_failovers=float(sel.failovers),
                   policy_swaps=float(sel.swaps), live_policies=float(len(sel.live)))
        return out

    def teardown(self) -> None:
        selector = getattr(self, "selector", None)
        if selector is not None:
            selector.close()
