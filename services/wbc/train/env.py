"""The WBC training environment: thousands of go2_arx5 robots on MuJoCo Warp, rsl-rl-lib's VecEnv interface.

Same MJCF and robot spec as the simulator service. MuJoCo Warp's arrays are shared with torch without copies
(wp.to_torch); the physics substeps of one policy step (PD kernel, step2, sensor copy, step1, TCP pose record)
are captured once into a CUDA graph on a GPU. On a CPU the same launches run directly (few envs: CI).

Timing (facts/wbc-training.md): physics 5 ms, decimation 4 -> 50 Hz; the action issued at policy step t acts
after control_latency_s (a buffer of past actions, chosen per physics substep), or, with
randomisation.control_latency_range_s, a latency drawn per episode; the observation sees the TCP pose
pose_latency_s old (a record of TCP poses at physics resolution), or, with randomisation.pose_latency_range_s, a
latency drawn per episode; preview targets are not delayed.
"""

from __future__ import annotations

import math

import mujoco
import mujoco_warp as mjw
import numpy as np
import torch
import warp as wp
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from umi_robots import RobotSpec, load_spec
from umi_sim.backend_warp import WarpGraph, _pd_kernel  # the one PD law of the Warp side (tau clipped)
from umi_sim.model import RobotModel
from umi_traj.packed import PackedTrajectories
from umi_wbc.geometry import quat_from_euler_xyz, quat_from_yaw, quat_to_mat, rotation_angle, se3
from umi_wbc.obs import ObsLayout, add_noise, build_actor_obs, invert_se3, noise_amplitudes, projected_gravity
from umi_wbc.train import terms
from umi_wbc.train.config import EnvConfig

wp.config.quiet = True
wp.config.log_level = wp.LOG_WARNING

NCONMAX_PER_WORLD = 24
NJMAX_PER_WORLD = 160


@wp.kernel
def _record_tcp_kernel(
    site_xpos: wp.array2d(dtype=wp.vec3), site_xmat: wp.array2d(dtype=wp.mat33), site: int, slot: int,
    pos_hist: wp.array3d(dtype=float), rot_hist: wp.array4d(dtype=float),
):
    world = wp.tid()
    p = site_xpos[world, site]
    r = site_xmat[world, site]
    for i in range(3):
        pos_hist[slot, world, i] = p[i]
        for k in range(3):
            rot_hist[slot, world, i, k] = r[i, k]


class WbcEnv(VecEnv):
    def __init__(self, cfg: EnvConfig, trajectories: PackedTrajectories, device: str = "cpu",
                 spec: RobotSpec | None = None):
        self.cfg = cfg
        self.device = torch.device(device)
        self.spec = spec or load_spec()
        self.model = RobotModel(self.spec)
        mjm = self.model.mj
        self.num_envs = n = cfg.num_envs
        self.num_actions = nj = self.spec.n_joints
        self.physics_dt_s = self.model.dt_s
        self.dt = self.physics_dt_s * cfg.decimation
        self.max_episode_length = math.ceil(cfg.episode_s / self.dt)
        self._episode_length = torch.zeros(n, dtype=torch.long, device=self.device)
        self.traj = trajectories
        self.layout = ObsLayout(self.spec.joint_names, self.spec.default_joint_pos_rad,
                                target_times_s=tuple(cfg.target_times_s), target_frame=cfg.target_frame)
        self._gen = torch.Generator(device=self.device).manual_seed(cfg.seed)
        self._noise_amp = noise_amplitudes(self.layout, self.device)
        self._reward_weights = torch.tensor([t.weight * self.dt for t in cfg.rewards.values()],
                                            device=self.device).unsqueeze(-1)
        wp.init()  # device_from_torch needs the runtime up
        self._wp_device = wp.device_from_torch(self.device) if self.device.type == "cuda" else wp.get_device("cpu")
        if self._wp_device.is_cuda:
            # One CUDA stream for torch and Warp: the two share memory without copies, so their work must be
            # ordered; and Warp's stream (unlike torch's legacy default stream) can be captured into a graph.
            # This sets torch's current stream for the whole process, training included.
            torch.cuda.set_stream(wp.stream_to_torch(self._wp_device.stream))

        # --- MuJoCo Warp model and data, with per-world copies of the randomised fields ---------------------
        with wp.ScopedDevice(self._wp_device):
            batched = {f: n for f in ("body_mass", "body_ipos", "geom_friction", "dof_damping", "dof_frictionloss")}
            self.m = mjw.put_model(mjm, batch_sizes=batched)
            mjd = mujoco.MjData(mjm)
            mujoco.mj_resetDataKeyframe(mjm, mjd, mjm.key(self.spec.home_keyframe).id)
            mujoco.mj_forward(mjm, mjd)
            self.d = mjw.put_data(mjm, mjd, nworld=n, nconmax=NCONMAX_PER_WORLD, njmax=NJMAX_PER_WORLD)
            self._sensordata_step2 = wp.zeros_like(self.d.sensordata)
        t = wp.to_torch
        self.qpos, self.qvel, self.ctrl = t(self.d.qpos), t(self.d.qvel), t(self.d.ctrl)
        self.xpos, self.geom_xpos = t(self.d.xpos), t(self.d.geom_xpos)
        self.site_xpos, self.site_xmat = t(self.d.site_xpos), t(self.d.site_xmat)
        self.sensordata = t(self._sensordata_step2)
        self.body_mass, self.body_ipos = t(self.m.body_mass), t(self.m.body_ipos)
        self.geom_friction, self.dof_damping = t(self.m.geom_friction), t(self.m.dof_damping)
        self.dof_frictionloss = t(self.m.dof_frictionloss)
        self._nominal = {k: v.clone() for k, v in (("body_mass", self.body_mass), ("body_ipos", self.body_ipos),
                                                   ("geom_friction", self.geom_friction),
                                                   ("dof_damping", self.dof_damping),
                                                   ("dof_frictionloss", self.dof_frictionloss))}
        f32 = {"dtype": torch.float32, "device": self.device}
        self.home_qpos = torch.tensor(self.model.home_qpos, **f32)
        self.default_q = torch.tensor(self.spec.default_joint_pos_rad, **f32)
        self.kp_nominal = torch.tensor(self.spec.kp, **f32)
        self.kd_nominal = torch.tensor(self.spec.kd, **f32)
        rng = torch.tensor(self.spec.joint_range_rad, **f32)
        self.q_lo, self.q_hi = rng[:, 0], rng[:, 1]

        # --- PD set-points per physics substep (control latency) -------------------------------------------
        self.control_lag, self._control_lag_range, longest = self._lag_steps(
            "control", cfg.control_latency_s, cfg.randomisation.control_latency_range_s, n)
        self._substeps_col = torch.arange(cfg.decimation, device=self.device).unsqueeze(1)
        self.action_hist = torch.zeros(-(-longest // cfg.decimation) + 1, n, nj, **f32)
        self.sub_targets = torch.zeros(cfg.decimation, n, nj, **f32)
        self._lag_index = self._action_lags(self.control_lag)  # (decimation, n): updated in place at resets
        self.kp = self.kp_nominal.repeat(n, 1)
        self.kd = self.kd_nominal.repeat(n, 1)
        self._wp_targets = [wp.from_torch(self.sub_targets[s]) for s in range(cfg.decimation)]
        self._wp_kp, self._wp_kd = wp.from_torch(self.kp), wp.from_torch(self.kd)
        self._wp_dq_target = wp.from_torch(torch.zeros(n, nj, **f32))  # velocity targets: always 0 in training
        self._wp_limit = wp.from_torch(torch.tensor(self.spec.torque_limit_nm, **f32))

        # --- TCP pose record (pose latency): (H + 1) x decimation slots at physics resolution, the newest
        # decimation written by the physics of each step; H policy steps of history cover the longest latency.
        self.pose_lag, self._pose_lag_range, max_lag = self._lag_steps(
            "pose", cfg.pose_latency_s, cfg.randomisation.pose_latency_range_s, n)
        history = max(1, -(-max_lag // cfg.decimation))
        self._hist_new = history * cfg.decimation  # first slot the physics writes
        self._env_ids = torch.arange(n, device=self.device)
        self.tcp_pos_hist = torch.zeros(self._hist_new + cfg.decimation, n, 3, **f32)
        self.tcp_rot_hist = torch.zeros(self._hist_new + cfg.decimation, n, 3, 3, **f32)
        self._wp_pos_hist, self._wp_rot_hist = wp.from_torch(self.tcp_pos_hist), wp.from_torch(self.tcp_rot_hist)
        # The physics substeps and step1 as graphs (on a GPU or the CPU), built at their first call.
        self._physics_graph = WarpGraph(self._substeps, self._wp_device)
        self._step1_graph = WarpGraph(lambda: mjw.step1(self.m, self.d), self._wp_device)

        # --- indices ------------------------------------------------------------------------------------
        m = self.model
        self.tcp_site = m.tcp_site_id
        self.foot_geoms = torch.tensor(m.foot_geom_ids, device=self.device)
        self.thigh_bodies = torch.tensor([mjm.body(f"{leg}_thigh").id for leg in ("FL", "FR", "RL", "RR")],
                                         device=self.device)
        self.foot_touch_adr = torch.tensor(m.foot_touch_adr, device=self.device)
        adr = torch.tensor(m.contact_found_adr, device=self.device)
        self.contact_force_adr = adr.unsqueeze(-1) + torch.arange(1, 4, device=self.device)  # (nb, 3)
        self.termination_mask = torch.tensor(m.termination_mask if cfg.terminate_on == "facts" else m.survival_mask,
                                             device=self.device)
        self.alignment_idx = torch.tensor([self.spec.joint_names.index(j) for j in
                                           cfg.rewards["body_ee_alignment"].params["joints"]], device=self.device)
        self.dr_bodies = torch.tensor([mjm.body(b).id for b in cfg.randomisation.mass_bodies], device=self.device)
        dr_geoms = np.append(m.foot_geom_ids, m.floor_geom_id)
        self.dr_geoms = torch.tensor(dr_geoms, device=self.device)
        self._first_dr_geom = int(dr_geoms[0])  # a host int: indexing with a device scalar syncs
        dr = cfg.randomisation
        # Made once: a tensor made from host data in a step is a host-to-device copy, which waits for the device.
        # The transport's position (3) and euler (3) noise std, drawn as one (N, 6) normal.
        self._transport_std = torch.tensor((*dr.transport_pos_std_m, *dr.transport_euler_std_rad), **f32)
        # Each reset's and each step's pushes' uniform draws as one rand each (a GPU step is bound by its launches).
        nb, spread = self.dr_bodies.numel(), (self.q_hi - self.q_lo) * dr.init_joint_range_frac
        self._reset_draws = _UniformDraws(
            n, self._gen, xy=((2,), -dr.init_xy_m, dr.init_xy_m), yaw=((), -dr.init_yaw_rad, dr.init_yaw_rad),
            joints=((nj,), -spread, spread), friction=((1,), *dr.friction_range),
            mass=((nb,), -dr.added_mass_kg, dr.added_mass_kg), com=((nb, 3), -dr.com_offset_m, dr.com_offset_m),
            kp=((nj,), *dr.kp_ratio), kd=((nj,), *dr.kd_ratio), damping=((nj,), *dr.joint_damping),
            frictionloss=((nj,), *dr.joint_friction))
        self._push_draws = _UniformDraws(n, self._gen, linear=((2,), -dr.push_linear_mps, dr.push_linear_mps),
                                         angular=((3,), -dr.push_angular_radps, dr.push_angular_radps))
        self.target_times = torch.tensor(cfg.target_times_s, **f32)
        # The env asks for targets at its episode time plus fixed offsets (now; the preview). Where the policy step
        # and the offsets are whole steps of the trajectories' grid (20 ms and 5 ms at 200 Hz, the defaults), it
        # looks them up by integer grid index: the samples that interpolating at those times gives (to float
        # rounding), in a few kernels instead of ~90 ops per lookup (a GPU step is bound by its kernel launches).
        steps = [self.dt * trajectories.rate_hz, *(t * trajectories.rate_hz for t in cfg.target_times_s)]
        on_grid = all(abs(v - round(v)) < 1e-6 for v in steps)
        self._grid_step = round(steps[0]) if on_grid else None
        long = {"dtype": torch.long, "device": self.device}
        self._now_offsets = (torch.zeros(1, **f32), torch.zeros(1, **long) if on_grid else None)
        self._preview_offsets = (self.target_times,
                                 torch.tensor([round(v) for v in steps[1:]], **long) if on_grid else None)

        # --- per-env task state -------------------------------------------------------------------------
        self.traj_id = torch.zeros(n, dtype=torch.long, device=self.device)
        self.task_offset = torch.eye(4, **f32).repeat(n, 1, 1)  # transports: targets' = offset @ trajectory
        self.action = torch.zeros(n, nj, **f32)
        self.last_action = torch.zeros(n, nj, **f32)
        self.dq_prev = torch.zeros(n, nj, **f32)
        self.kp_ratio = torch.ones(n, nj, **f32)
        self.kd_ratio = torch.ones(n, nj, **f32)
        self.err_ema = torch.tensor([1.0, 1.0], **f32)  # position (m), orientation (rad) for the curriculum
        # The curriculum lives on the device (levels, sigmas, thresholds): stepping it never waits for the GPU.
        cur = cfg.curriculum
        self._sigma_level = torch.zeros(2, dtype=torch.long, device=self.device)
        self._sigmas = [torch.tensor(cur.pos_sigmas_m2, **f32), torch.tensor(cur.orn_sigmas_rad, **f32)]
        self._thresholds = [torch.tensor(cur.pos_thresholds_m, **f32), torch.tensor(cur.orn_thresholds_rad, **f32)]
        self._nan_resets = torch.zeros((), dtype=torch.long, device=self.device)
        self._eye4 = torch.eye(4, **f32)
        self._base_start = torch.tensor(cfg.base_start_m, **f32)
        self._obs = None
        self._graphs: _StepGraphs | None = None
        self.reset_all()

    @property
    def episode_length_buf(self) -> torch.Tensor:
        """Policy steps since each env's reset (N,)."""
        return self._episode_length

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        # rsl-rl's runner assigns random lengths at the start of learn(); copied, so that the storage stays the one
        # that the step graphs (capture_step_graphs) read and write. (`buf += 1` hands the same tensor back.)
        if value is not self._episode_length:
            self._episode_length.copy_(value)

    # --- physics ---------------------------------------------------------------------------------------------
    def _substeps(self) -> None:
        dec = self.cfg.decimation
        for s in range(dec):
            wp.launch(_pd_kernel, dim=(self.num_envs, self.num_actions),
                      inputs=[self.d.qpos, self.d.qvel, self._wp_targets[s], self._wp_dq_target, self._wp_kp,
                              self._wp_kd, self._wp_limit], outputs=[self.d.ctrl])
            mjw.step2(self.m, self.d)
            wp.copy(self._sensordata_step2, self.d.sensordata)
            mjw.step1(self.m, self.d)
            wp.launch(_record_tcp_kernel, dim=self.num_envs,
                      inputs=[self.d.site_xpos, self.d.site_xmat, self.tcp_site, self._hist_new + s],
                      outputs=[self._wp_pos_hist, self._wp_rot_hist])

    def _physics(self) -> None:
        self._physics_graph()

    def _step1(self) -> None:
        """Positions and velocities of a state written from torch (resets, pushes) for every world (step1 again
        on an untouched world recomputes the same values), as a graph: no Python launches."""
        self._step1_graph()

    def _record_reset_tcp(self, reset: torch.Tensor) -> None:
        """The TCP record of the envs in ``reset`` (a mask) starts at their new pose (after step1)."""
        m = reset.view(1, -1, 1)
        self.tcp_pos_hist.copy_(torch.where(m, self.site_xpos[:, self.tcp_site].unsqueeze(0), self.tcp_pos_hist))
        self.tcp_rot_hist.copy_(torch.where(m.unsqueeze(-1), self.site_xmat[:, self.tcp_site].unsqueeze(0),
                                            self.tcp_rot_hist))

    # --- targets ---------------------------------------------------------------------------------------------
    def _targets_in_task(self, times_s: torch.Tensor) -> torch.Tensor:
        """(N, M) absolute episode times -> (N, M, 4, 4) TCP targets in the task (world) frame."""
        pos, quat, _ = self.traj.lookup(self.traj_id, times_s)
        return self._in_task(pos, quat)

    def _targets_ahead(self, offsets: tuple[torch.Tensor, torch.Tensor | None]) -> torch.Tensor:
        """(N, M, 4, 4) TCP targets in the task frame at the episode's time plus ``offsets`` (seconds (M,); whole
        grid steps (M,), or None where they are not on the trajectories' grid)."""
        offsets_s, offsets_i = offsets
        if offsets_i is None:
            return self._targets_in_task(self._episode_time_s().unsqueeze(-1) + offsets_s)
        index = self.episode_length_buf.unsqueeze(-1) * self._grid_step + offsets_i
        pos, quat, _ = self.traj.lookup_index(self.traj_id, index)
        return self._in_task(pos, quat)

    def target_pos_at_m(self, offsets_s: torch.Tensor) -> torch.Tensor:
        """(N, M, 3) target positions at the episode's time plus ``offsets_s`` (M,), task frame, whatever the
        controller previews (umi wbc eval's settled steps)."""
        return self._targets_ahead((offsets_s, None))[..., :3, 3]

    def _in_task(self, pos: torch.Tensor, quat: torch.Tensor) -> torch.Tensor:
        """Trajectory poses (N, M, 3) + (N, M, 4) -> (N, M, 4, 4) in the task frame (transports move it)."""
        return self.task_offset.unsqueeze(1) @ se3(quat_to_mat(quat), pos)

    def _episode_time_s(self) -> torch.Tensor:
        return self.episode_length_buf.float() * self.dt

    # --- VecEnv ----------------------------------------------------------------------------------------------
    def get_observations(self) -> TensorDict:
        return self._obs if self._graphs is None else self._obs.clone()

    def _compute_obs(self) -> TensorDict:
        delayed = self.tcp_pos_hist.shape[0] - 1 - self.pose_lag  # per env: the slot pose_lag physics steps ago
        base_quat = self.qpos[:, 3:7]
        base = se3(quat_to_mat(base_quat), self.qpos[:, 0:3])
        tcp_delayed = se3(self.tcp_rot_hist[delayed, self._env_ids], self.tcp_pos_hist[delayed, self._env_ids])
        targets = self._targets_ahead(self._preview_offsets)
        args = (self.layout, self.qpos[:, 7:], self.qvel[:, 6:], base_quat, self.qvel[:, 3:6], tcp_delayed, base,
                targets, self.action, self.default_q)
        clean = build_actor_obs(*args)
        actor = add_noise(self.layout, clean, self._gen, self._noise_amp)
        rot = base[:, :3, :3]
        lin_vel_body = (rot.transpose(-1, -2) @ self.qvel[:, 0:3].unsqueeze(-1)).squeeze(-1)
        privileged = torch.cat((lin_vel_body, self.kp_ratio, self.kd_ratio,
                                self.geom_friction[:, self._first_dr_geom, :1],
                                self.body_mass[:, self.dr_bodies] - self._nominal["body_mass"][:, self.dr_bodies],
                                (self.body_ipos[:, self.dr_bodies] - self._nominal["body_ipos"][:, self.dr_bodies])
                                .reshape(self.num_envs, -1),
                                self.dof_damping[:, 6:], self.dof_frictionloss[:, 6:]), dim=-1)
        return TensorDict({"actor": actor, "critic": torch.cat((clean, privileged), dim=-1)},
                          batch_size=[self.num_envs], device=self.device)

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        # Phases of torch work around the Warp graphs (physics; step1 after resets); on a GPU each torch phase
        # can be a CUDA graph of its own (capture_step_graphs): Warp's graphs cannot be launched inside one.
        if self._graphs is not None:
            return self._graphs.step(actions)
        self._apply_action(actions)
        self._physics()
        reward, dones, time_out, log = self._after_physics()
        self._step1()
        self._after_step1(dones)
        return self._obs, reward, dones, {"time_outs": time_out, "log": log}

    def _lag_steps(self, name: str, fixed_s: float, range_s: tuple[float, float] | None,
                   n: int) -> tuple[torch.Tensor, tuple[int, int] | None, int]:
        """A latency (pose or control) in physics steps: each env's lag (the fixed one until a reset draws from
        the range), the range (None: fixed) and the longest lag the buffers must hold."""
        if fixed_s < 0.0 or (range_s is not None and not 0.0 <= range_s[0] <= range_s[1]):
            raise ValueError(f"{name}_latency_s {fixed_s}, randomisation.{name}_latency_range_s {range_s}: give a "
                             "latency >= 0 and a range (low, high) with 0 <= low <= high")
        steps = None if range_s is None else (round(range_s[0] / self.physics_dt_s),
                                              round(range_s[1] / self.physics_dt_s))
        fixed = round(fixed_s / self.physics_dt_s)
        lag = torch.full((n,), fixed, dtype=torch.long, device=self.device)
        return lag, steps, fixed if steps is None else steps[1]

    def _redraw_lag(self, lag: torch.Tensor, steps: tuple[int, int], mask: torch.Tensor) -> None:
        """The reset envs' (mask) lags drawn anew from ``steps``, in place (every env draws, as all resets do)."""
        drawn = torch.randint(steps[0], steps[1] + 1, lag.shape, generator=self._gen, device=self.device)
        lag.copy_(torch.where(mask, drawn, lag))

    def _action_lags(self, control_lag: torch.Tensor) -> torch.Tensor:
        """(decimation, n): how many policy steps back the action is that substep s of each env applies. Substep s
        of policy step t applies the action issued at policy step floor((t * decimation + s - L) / decimation), L
        the env's control latency in physics steps: the lag is the same for every t."""
        return -torch.div(self._substeps_col - control_lag, self.cfg.decimation, rounding_mode="floor")

    def _apply_action(self, actions: torch.Tensor) -> None:
        cfg = self.cfg
        self.last_action.copy_(self.action)
        self.action.copy_(torch.nan_to_num(actions.clamp(-100.0, 100.0)))
        self.action_hist[1:] = self.action_hist[:-1].clone()
        self.action_hist[0] = self.action
        # Each substep's target from the action its lag points at, for all substeps and envs in one indexed op.
        torch.add(self.default_q, self.action_hist[self._lag_index, self._env_ids], alpha=self.spec.action_scale,
                  out=self.sub_targets)
        self.tcp_pos_hist[: self._hist_new] = self.tcp_pos_hist[cfg.decimation:].clone()
        self.tcp_rot_hist[: self._hist_new] = self.tcp_rot_hist[cfg.decimation:].clone()
        self.dq_prev.copy_(self.qvel[:, 6:])

    def _after_physics(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict]:
        """Rewards, terminations, the curriculum, perturbations and resets on the state the action led to."""
        cfg = self.cfg
        self.episode_length_buf += 1

        # --- rewards on the state the action led to --------------------------------------------------------
        target = self._targets_ahead(self._now_offsets)[:, 0]
        tcp_pos, tcp_rot = self.tcp_pos_hist[-1], self.tcp_rot_hist[-1]
        pos_err = (tcp_pos - target[:, :3, 3]).norm(dim=-1)
        orn_err = rotation_angle(tcp_rot, target[:, :3, :3])
        contact_force = self.sensordata[:, self.contact_force_adr].norm(dim=-1)  # (N, nb)
        state = terms.StepState(
            q_rad=self.qpos[:, 7:], dq_radps=self.qvel[:, 6:], dq_prev_radps=self.dq_prev, tau_nm=self.ctrl,
            action=self.action, last_action=self.last_action, base_pos_m=self.qpos[:, 0:3],
            gravity_body=projected_gravity(self.qpos[:, 3:7]), pos_err_m=pos_err, orn_err_rad=orn_err,
            foot_force_n=self.sensordata[:, self.foot_touch_adr], foot_xy_m=self.geom_xpos[:, self.foot_geoms, :2],
            hip_xy_m=self.xpos[:, self.thigh_bodies, :2], contact_force_n=contact_force, policy_dt_s=self.dt,
        )
        cur = cfg.curriculum
        # torch.take, not sigmas[level]: indexing with a 0-d tensor reads its value on the host (a GPU sync).
        sigma_pos = torch.take(self._sigmas[0], self._sigma_level[0])
        sigma_orn = torch.take(self._sigmas[1], self._sigma_level[1])
        values = {
            "pose_reaching": terms.pose_reaching(state, sigma_pos, sigma_orn, **cfg.rewards["pose_reaching"].params),
            "joint_limit": terms.joint_limit(state, self.q_lo, self.q_hi, **cfg.rewards["joint_limit"].params),
            "joint_acc": terms.joint_acc(state),
            "joint_torque": terms.joint_torque(state),
            "root_height": terms.root_height(state, **cfg.rewards["root_height"].params),
            "collision": terms.collision(state, **cfg.rewards["collision"].params),
            "action_rate": terms.action_rate(state),
            "body_ee_alignment": terms.body_ee_alignment(state, self.alignment_idx),
            "even_mass": terms.even_mass(state),
            "feet_under_hips": terms.feet_under_hips(state, **cfg.rewards["feet_under_hips"].params),
            "orientation": terms.orientation(state),
        }
        # All terms in one stack: a few kernels for the weighted sum and the per-term means, not four per term.
        weighted = torch.stack([values[name] for name in cfg.rewards]) * self._reward_weights  # (terms, N)
        means = weighted.mean(-1)
        log = {f"/reward/{name}": means[k] for k, name in enumerate(cfg.rewards)}
        reward = torch.clamp(weighted.sum(0), min=0.0)

        # --- terminations ----------------------------------------------------------------------------------
        # The mask ANDed, not used as an index: a boolean index makes the device count its entries for the host.
        terminal = ((contact_force > cfg.termination_force_n) & self.termination_mask).any(-1)
        # Per-env results of this step, for evaluation (umi wbc eval).
        self.step_pos_err_m, self.step_orn_err_rad, self.step_contact_force_n = pos_err, orn_err, contact_force
        self.step_target_pos_m, self.step_tcp_pos_m = target[:, :3, 3], tcp_pos  # task frame
        finite = torch.isfinite(self.qpos).all(-1) & torch.isfinite(self.qvel).all(-1)
        self._nan_resets += (~finite).sum()
        reward = torch.where(finite, reward, torch.zeros_like(reward))
        time_out = self.episode_length_buf >= self.max_episode_length
        dones = terminal | time_out | ~finite
        # State is updated in place (here and everywhere in the step): a CUDA graph of the step would keep reading
        # the storage it was captured with (tests/test_wbc_train.py pins this).
        self.err_ema.mul_(1 - cur.ema_rate).add_(cur.ema_rate * torch.stack(
            (torch.nan_to_num(pos_err, nan=1.0).mean(), torch.nan_to_num(orn_err, nan=1.0).mean())))
        log.update({"/track/pos_err_m": pos_err.mean(), "/track/orn_err_rad": orn_err.mean(),
                    "/curriculum/sigma_pos_m2": sigma_pos, "/curriculum/sigma_orn_rad": sigma_orn,
                    "/episode/terminated": terminal.float().mean(), "/episode/nan_resets": self._nan_resets.float()})

        # --- perturbations (pushes, transports) and resets -----------------------------------------------
        # Masks, not index lists, and no Python branch on a device value: nothing here waits for the GPU, so
        # the CPU queues this step's work while the physics graph still runs.
        self._perturb()
        self._step_curriculum(dones.any())
        self._reset(dones)
        return reward, dones, time_out, log

    def _after_step1(self, reset: torch.Tensor) -> None:
        self._record_reset_tcp(reset)
        self._obs = self._compute_obs()

    def capture_step_graphs(self, warmup_steps: int = 3) -> None:
        """CUDA only: from now on each step replays its three torch phases as CUDA graphs around the Warp graphs
        (a launch each instead of ~630 op dispatches; on an H100 at 4096 envs, 1.03x the eager step, which no
        longer waits for the device: docs/wbc.md). Every env is reset afterwards (the warm-up and the capture
        step the physics); the curriculum is kept."""
        if self.device.type != "cuda":
            raise ValueError(f"step graphs are CUDA graphs; this env runs on {self.device}: leave them off there")
        saved = self.curriculum_state()
        self._graphs = None
        zero = torch.zeros(self.num_envs, self.num_actions, device=self.device)
        for _ in range(warmup_steps):  # kernels compiled, Warp's graphs captured, the allocator warm
            self.step(zero)
        torch.cuda.synchronize()
        self._graphs = _StepGraphs(self)
        self.set_curriculum_state(saved)
        self._nan_resets.zero_()
        self.reset_all()

    # --- resets, randomisation, perturbations ------------------------------------------------------------
    def reset_all(self, traj_ids: torch.Tensor | None = None) -> None:
        """Every env starts again; ``traj_ids`` (N,): the trajectory each one follows, instead of a random draw
        (an evaluation that covers its set in order, each trajectory once)."""
        every = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)
        self._reset(every)
        if traj_ids is not None:
            self.traj_id.copy_(traj_ids)
        self._step1()
        self._after_step1(every)

    def _reset(self, mask: torch.Tensor) -> None:
        """Reset the envs in ``mask``: fresh draws for every env, kept where the mask is set (a few thousand
        random numbers cost less than the GPU sync that selecting the envs would)."""
        dr = self.cfg.randomisation
        n = self.num_envs
        m1 = mask.unsqueeze(-1)
        qpos = self.home_qpos.repeat(n, 1)
        qpos[:, 0:3] = self._base_start
        if dr.enabled:
            draw = self._reset_draws()
            qpos[:, 0:2] += draw["xy"]
            qpos[:, 3:7] = quat_from_yaw(draw["yaw"])
            qpos[:, 7:] += draw["joints"]
        qpos[:, 7:] = torch.clamp(qpos[:, 7:], self.q_lo, self.q_hi)
        # In place: Warp holds these buffers.
        self.qpos.copy_(torch.where(m1, qpos, self.qpos))
        self.qvel.masked_fill_(m1, 0.0)
        self.episode_length_buf.masked_fill_(mask, 0)
        self.action.masked_fill_(m1, 0.0)
        self.last_action.masked_fill_(m1, 0.0)
        self.action_hist.masked_fill_(m1.unsqueeze(0), 0.0)
        self.task_offset.copy_(torch.where(m1.unsqueeze(-1), self._eye4, self.task_offset))
        new_traj = torch.randint(0, len(self.traj), (n,), generator=self._gen, device=self.device)
        self.traj_id.copy_(torch.where(mask, new_traj, self.traj_id))
        for name, nominal in self._nominal.items():
            field = getattr(self, name)
            field.copy_(torch.where(mask.view(-1, *(1,) * (field.dim() - 1)), nominal, field))
        if dr.enabled:
            # Reset envs are at their nominal values now: the draws are added to those.
            self.geom_friction[:, self.dr_geoms, 0] = torch.where(m1, draw["friction"],
                                                                  self.geom_friction[:, self.dr_geoms, 0])
            mass = self.body_mass[:, self.dr_bodies]
            self.body_mass[:, self.dr_bodies] = torch.where(m1, mass + draw["mass"], mass)
            ipos = self.body_ipos[:, self.dr_bodies]
            self.body_ipos[:, self.dr_bodies] = torch.where(m1.unsqueeze(-1), ipos + draw["com"], ipos)
            self.kp_ratio.copy_(torch.where(m1, draw["kp"], self.kp_ratio))
            self.kd_ratio.copy_(torch.where(m1, draw["kd"], self.kd_ratio))
            self.dof_damping[:, 6:] = torch.where(m1, draw["damping"], self.dof_damping[:, 6:])
            self.dof_frictionloss[:, 6:] = torch.where(m1, draw["frictionloss"], self.dof_frictionloss[:, 6:])
            if self._pose_lag_range is not None:
                self._redraw_lag(self.pose_lag, self._pose_lag_range, mask)
            if self._control_lag_range is not None:
                self._redraw_lag(self.control_lag, self._control_lag_range, mask)
                self._lag_index.copy_(self._action_lags(self.control_lag))
        else:
            self.kp_ratio.masked_fill_(m1, 1.0)
            self.kd_ratio.masked_fill_(m1, 1.0)
        self.kp.copy_(self.kp_nominal * self.kp_ratio)
        self.kd.copy_(self.kd_nominal * self.kd_ratio)

    def _perturb(self) -> None:
        """Pushes and transports of the envs due (masks; every env draws, the due ones use the draw)."""
        dr = self.cfg.randomisation
        if not dr.enabled:
            return
        n = self.num_envs
        if dr.pushes:
            due = self._due(dr.push_every_s).unsqueeze(-1)
            push = self._push_draws()
            self.qvel[:, 0:2] += torch.where(due, push["linear"], 0.0)
            w_world = push["angular"]
            rot = quat_to_mat(self.qpos[:, 3:7])
            self.qvel[:, 3:6] += torch.where(due, (rot.transpose(-1, -2) @ w_world.unsqueeze(-1)).squeeze(-1), 0.0)
        if dr.transports:
            due = self._due(dr.transport_every_s).view(-1, 1, 1)
            # The robot appears moved by a random rigid motion about its base (an odometry jump): the targets
            # move by the inverse, so the task frame jumps while the physics goes on untouched.
            noise = torch.randn((n, 6), generator=self._gen, device=self.device) * self._transport_std
            d_pos, e = noise[:, :3], noise[:, 3:]
            rot = quat_to_mat(quat_from_euler_xyz(e[:, 0], e[:, 1], e[:, 2]))
            base = self.qpos[:, 0:3]
            move = se3(rot, base + d_pos - (rot @ base.unsqueeze(-1)).squeeze(-1))
            self.task_offset.copy_(torch.where(due, invert_se3(move) @ self.task_offset, self.task_offset))

    def _due(self, every_s: float) -> torch.Tensor:
        """Mask of the envs whose episode has just completed another ``every_s`` (pushes, transports)."""
        steps = self.episode_length_buf
        every = max(1, round(every_s / self.dt))
        return (steps % every == 0) & (steps > 0)

    @property
    def sigma_level(self) -> list[int]:
        """The curriculum's (position, orientation) levels (reading them waits for the GPU: logs, checkpoints)."""
        return [int(v) for v in self._sigma_level.tolist()]

    @property
    def nan_resets(self) -> int:
        return int(self._nan_resets)

    def curriculum_state(self) -> dict:
        """What a checkpoint must carry besides the networks for a resumed run to go on where it stopped."""
        return {"sigma_level": self.sigma_level, "err_ema": self.err_ema.tolist()}

    def set_curriculum_state(self, state: dict) -> None:
        # A run resumed with fewer levels than it reached (--pos-curriculum) goes on at the last of them.
        levels = [min(int(v), len(s) - 1) for v, s in zip(state["sigma_level"], self._sigmas, strict=True)]
        self._sigma_level.copy_(torch.tensor(levels, dtype=torch.long))
        self.err_ema.copy_(torch.tensor(state["err_ema"], dtype=torch.float32))

    def curriculum_tensors(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(error EMA (2,), levels (2,)) on the device, as they are (ranks agree on them: umi_wbc.train.dist)."""
        return self.err_ema, self._sigma_level

    def set_curriculum_tensors(self, err_ema: torch.Tensor, level: torch.Tensor) -> None:
        self.err_ema.copy_(err_ema)
        self._sigma_level.copy_(level)

    def _step_curriculum(self, any_reset: torch.Tensor) -> None:
        """One level up per axis when its error EMA is below the next level's threshold, at steps with a reset."""
        levels = []
        for axis in (0, 1):
            level, top = self._sigma_level[axis], len(self._sigmas[axis]) - 1
            nxt = (level + 1).clamp(max=top)
            up = any_reset & (level < top) & (self.err_ema[axis] < torch.take(self._thresholds[axis], nxt))
            levels.append(torch.where(up, nxt, level))
        self._sigma_level.copy_(torch.stack(levels))


class _UniformDraws:
    """Named uniform draws of different ranges and shapes for N envs from one torch.rand and one fused
    multiply-add (two kernels, where a draw of its own cost three): ``draws()`` -> {name: (N, *shape)}, views of
    one block. Ranges: numbers or tensors of the draw's shape (the device's)."""

    def __init__(self, n: int, gen: torch.Generator, **draws: tuple[tuple[int, ...], object, object]):
        self.n, self.gen, device = n, gen, gen.device
        lo, span, self.parts, start = [], [], [], 0
        for name, (shape, low, high) in draws.items():
            low_t = torch.as_tensor(low, dtype=torch.float32, device=device).expand(shape).reshape(-1)
            high_t = torch.as_tensor(high, dtype=torch.float32, device=device).expand(shape).reshape(-1)
            lo.append(low_t)
            span.append(high_t - low_t)
            self.parts.append((name, start, low_t.numel(), shape))
            start += low_t.numel()
        self.lo, self.span = torch.cat(lo), torch.cat(span)

    def __call__(self) -> dict[str, torch.Tensor]:
        u = torch.rand((self.n, self.lo.numel()), generator=self.gen, device=self.gen.device)
        u = torch.addcmul(self.lo, u, self.span)
        return {name: u[:, s:s + w].view(self.n, *shape) for name, s, w, shape in self.parts}


class _StepGraphs:
    """WbcEnv.step's torch phases captured as three CUDA graphs, replayed between the env's Warp launches on the
    one stream that torch and Warp share (Warp cannot launch a graph on a stream being captured). The env updates
    its state in place (tests/test_wbc_train.py pins that), so the graphs keep reading and writing its tensors;
    its torch.Generator is registered with each graph, so that its draws advance on every replay."""

    def __init__(self, env: WbcEnv):
        self.env = env
        self.actions = torch.zeros(env.num_envs, env.num_actions, device=env.device)
        stream = torch.cuda.current_stream()  # Warp's stream (the env made it torch's current one)
        self.graphs = [torch.cuda.CUDAGraph() for _ in range(3)]
        for g in self.graphs:
            g.register_generator_state(env._gen)
        pool = torch.cuda.graph_pool_handle()
        # Capturing records without running: the physics and step1 in between run once on unchanged inputs.
        with torch.cuda.graph(self.graphs[0], pool=pool, stream=stream):
            env._apply_action(self.actions)
        env._physics()
        with torch.cuda.graph(self.graphs[1], pool=pool, stream=stream):
            self.out = env._after_physics()
        env._step1()
        with torch.cuda.graph(self.graphs[2], pool=pool, stream=stream):
            env._after_step1(self.out[1])
        self.obs = env._obs

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        env, (g_action, g_after, g_obs) = self.env, self.graphs
        self.actions.copy_(actions)
        g_action.replay()
        env._physics()
        g_after.replay()
        env._step1()
        g_obs.replay()
        env._obs = self.obs
        # Copies out of the graphs' pool, which the next replay overwrites: rsl-rl keeps references across a step
        # (PPO.act holds the observation it acted on until process_env_step stores it, after the next env.step;
        # the logger keeps each step's log values until it writes a line).
        reward, dones, time_out, log = self.out
        values = torch.stack(list(log.values()))
        return (self.obs.clone(), reward.clone(), dones.clone(),
                {"time_outs": time_out.clone(), "log": dict(zip(log, values.unbind(), strict=True))})


__all__ = ["WbcEnv"]
