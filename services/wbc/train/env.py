"""The WBC training environment: thousands of go2_arx5 robots on MuJoCo Warp, rsl-rl-lib's VecEnv interface.

Same MJCF and robot spec as the simulator service. MuJoCo Warp's arrays are shared with torch without copies
(wp.to_torch); the physics substeps of one policy step (PD kernel, step2, sensor copy, step1, TCP pose record)
are captured once into a CUDA graph on a GPU. On a CPU the same launches run directly (few envs: CI).

Timing (facts/wbc-training.md): physics 5 ms, decimation 4 -> 50 Hz; the action issued at policy step t acts
after control_latency_s (a buffer of past actions, chosen per physics substep); the observation sees the TCP pose
pose_latency_s old (a record of TCP poses at physics resolution); preview targets are not delayed.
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
from umi_sim.backend_warp import _pd_kernel  # the one PD law of the Warp side (tau clipped)
from umi_sim.model import RobotModel
from umi_traj.packed import PackedTrajectories
from umi_wbc.geometry import quat_from_euler_xyz, quat_from_yaw, quat_to_mat, rotation_angle, se3
from umi_wbc.obs import ObsLayout, add_noise, build_actor_obs, invert_se3, projected_gravity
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
        self.episode_length_buf = torch.zeros(n, dtype=torch.long, device=self.device)
        self.traj = trajectories
        self.layout = ObsLayout(self.spec.joint_names, self.spec.default_joint_pos_rad,
                                target_times_s=tuple(cfg.target_times_s), target_frame=cfg.target_frame)
        self._gen = torch.Generator(device=self.device).manual_seed(cfg.seed)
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
        latency_steps = round(cfg.control_latency_s / self.physics_dt_s)
        # The substep s of policy step t applies the action issued at policy step floor((t*dec + s - L) / dec):
        # "lag" = how many policy steps back, the same for every t.
        self._lags = [-((s - latency_steps) // cfg.decimation) for s in range(cfg.decimation)]
        self.action_hist = torch.zeros(max(self._lags) + 1, n, nj, **f32)
        self.sub_targets = torch.zeros(cfg.decimation, n, nj, **f32)
        self.kp = self.kp_nominal.repeat(n, 1)
        self.kd = self.kd_nominal.repeat(n, 1)
        self._wp_targets = [wp.from_torch(self.sub_targets[s]) for s in range(cfg.decimation)]
        self._wp_kp, self._wp_kd = wp.from_torch(self.kp), wp.from_torch(self.kd)
        self._wp_dq_target = wp.from_torch(torch.zeros(n, nj, **f32))  # velocity targets: always 0 in training
        self._wp_limit = wp.from_torch(torch.tensor(self.spec.torque_limit_nm, **f32))

        # --- TCP pose record (pose latency): 2 x decimation slots, the newest decimation written per step ----
        self._pose_lag = round(cfg.pose_latency_s / self.physics_dt_s)
        if self._pose_lag > cfg.decimation:
            raise ValueError("pose_latency_s longer than one policy step is not supported")
        self.tcp_pos_hist = torch.zeros(2 * cfg.decimation, n, 3, **f32)
        self.tcp_rot_hist = torch.zeros(2 * cfg.decimation, n, 3, 3, **f32)
        self._wp_pos_hist, self._wp_rot_hist = wp.from_torch(self.tcp_pos_hist), wp.from_torch(self.tcp_rot_hist)
        self._graph = None

        # --- indices ------------------------------------------------------------------------------------
        m = self.model
        self.tcp_site = m.tcp_site_id
        self.foot_geoms = torch.tensor(m.foot_geom_ids, device=self.device)
        self.thigh_bodies = torch.tensor([mjm.body(f"{leg}_thigh").id for leg in ("FL", "FR", "RL", "RR")],
                                         device=self.device)
        self.foot_touch_adr = torch.tensor(m.foot_touch_adr, device=self.device)
        adr = torch.tensor(m.contact_found_adr, device=self.device)
        self.contact_force_adr = adr.unsqueeze(-1) + torch.arange(1, 4, device=self.device)  # (nb, 3)
        self.termination_mask = torch.tensor(m.termination_mask, device=self.device)
        self.alignment_idx = torch.tensor([self.spec.joint_names.index(j) for j in
                                           cfg.rewards["body_ee_alignment"].params["joints"]], device=self.device)
        self.dr_bodies = torch.tensor([mjm.body(b).id for b in cfg.randomisation.mass_bodies], device=self.device)
        self.dr_geoms = torch.tensor(np.append(m.foot_geom_ids, m.floor_geom_id), device=self.device)
        self.target_times = torch.tensor(cfg.target_times_s, **f32)

        # --- per-env task state -------------------------------------------------------------------------
        self.traj_id = torch.zeros(n, dtype=torch.long, device=self.device)
        self.task_offset = torch.eye(4, **f32).repeat(n, 1, 1)  # transports: targets' = offset @ trajectory
        self.action = torch.zeros(n, nj, **f32)
        self.last_action = torch.zeros(n, nj, **f32)
        self.dq_prev = torch.zeros(n, nj, **f32)
        self.kp_ratio = torch.ones(n, nj, **f32)
        self.kd_ratio = torch.ones(n, nj, **f32)
        self.err_ema = torch.tensor([1.0, 1.0], **f32)  # position (m), orientation (rad) for the curriculum
        self.sigma_level = [0, 0]
        self.nan_resets = 0
        self._obs = None
        self.reset_all()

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
                      inputs=[self.d.site_xpos, self.d.site_xmat, self.tcp_site, dec + s],
                      outputs=[self._wp_pos_hist, self._wp_rot_hist])

    def _physics(self) -> None:
        with wp.ScopedDevice(self._wp_device):
            if self._wp_device.is_cuda:
                if self._graph is None:
                    # The first policy step runs uncaptured (compiling every kernel); capturing records the
                    # same launches without executing them, for every later step.
                    self._substeps()
                    with wp.ScopedCapture() as capture:
                        self._substeps()
                    self._graph = capture.graph
                    return
                wp.capture_launch(self._graph)
            else:
                self._substeps()

    def _forward_positions(self, reset_ids: torch.Tensor | None = None) -> None:
        """Positions and velocities of a state written from torch (resets, pushes); reset envs' TCP record
        starts at their new pose."""
        with wp.ScopedDevice(self._wp_device):
            mjw.step1(self.m, self.d)
        if reset_ids is not None and reset_ids.numel():
            self.tcp_pos_hist[:, reset_ids] = self.site_xpos[reset_ids, self.tcp_site]
            self.tcp_rot_hist[:, reset_ids] = self.site_xmat[reset_ids, self.tcp_site]

    # --- targets ---------------------------------------------------------------------------------------------
    def _targets_in_task(self, times_s: torch.Tensor) -> torch.Tensor:
        """(N, M) absolute episode times -> (N, M, 4, 4) TCP targets in the task (world) frame."""
        pos, quat, _ = self.traj.lookup(self.traj_id, times_s)
        return self.task_offset.unsqueeze(1) @ se3(quat_to_mat(quat), pos)

    def _episode_time_s(self) -> torch.Tensor:
        return self.episode_length_buf.float() * self.dt

    # --- VecEnv ----------------------------------------------------------------------------------------------
    def get_observations(self) -> TensorDict:
        return self._obs

    def _compute_obs(self) -> TensorDict:
        dec = self.cfg.decimation
        now = 2 * dec - 1
        delayed = now - self._pose_lag
        base_quat = self.qpos[:, 3:7]
        base = se3(quat_to_mat(base_quat), self.qpos[:, 0:3])
        tcp_delayed = se3(self.tcp_rot_hist[delayed], self.tcp_pos_hist[delayed])
        targets = self._targets_in_task(self._episode_time_s().unsqueeze(-1) + self.target_times)
        args = (self.layout, self.qpos[:, 7:], self.qvel[:, 6:], base_quat, self.qvel[:, 3:6], tcp_delayed, base,
                targets, self.action, self.default_q)
        clean = build_actor_obs(*args)
        actor = add_noise(self.layout, clean, self._gen)
        rot = quat_to_mat(base_quat)
        lin_vel_body = (rot.transpose(-1, -2) @ self.qvel[:, 0:3].unsqueeze(-1)).squeeze(-1)
        privileged = torch.cat((lin_vel_body, self.kp_ratio, self.kd_ratio, self.geom_friction[:, self.dr_geoms[0], :1],
                                self.body_mass[:, self.dr_bodies] - self._nominal["body_mass"][:, self.dr_bodies],
                                (self.body_ipos[:, self.dr_bodies] - self._nominal["body_ipos"][:, self.dr_bodies])
                                .reshape(self.num_envs, -1),
                                self.dof_damping[:, 6:], self.dof_frictionloss[:, 6:]), dim=-1)
        return TensorDict({"actor": actor, "critic": torch.cat((clean, privileged), dim=-1)},
                          batch_size=[self.num_envs], device=self.device)

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        cfg = self.cfg
        n = self.num_envs
        self.last_action.copy_(self.action)
        self.action.copy_(torch.nan_to_num(actions.clamp(-100.0, 100.0)))
        self.action_hist[1:] = self.action_hist[:-1].clone()
        self.action_hist[0] = self.action
        for s, lag in enumerate(self._lags):
            self.sub_targets[s] = self.default_q + self.spec.action_scale * self.action_hist[lag]
        self.tcp_pos_hist[: cfg.decimation] = self.tcp_pos_hist[cfg.decimation:].clone()
        self.tcp_rot_hist[: cfg.decimation] = self.tcp_rot_hist[cfg.decimation:].clone()
        self.dq_prev.copy_(self.qvel[:, 6:])
        self._physics()
        self.episode_length_buf += 1

        # --- rewards on the state the action led to --------------------------------------------------------
        t_now = self._episode_time_s()
        target = self._targets_in_task(t_now.unsqueeze(-1))[:, 0]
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
        sigma_pos = cur.pos_sigmas_m2[self.sigma_level[0]]
        sigma_orn = cur.orn_sigmas_rad[self.sigma_level[1]]
        values = {
            "pose_reaching": terms.pose_reaching(state, sigma_pos, sigma_orn),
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
        reward = torch.zeros(n, device=self.device)
        log = {}
        for name, term in cfg.rewards.items():
            r = values[name] * term.weight * self.dt
            reward += r
            log[f"/reward/{name}"] = r.mean()
        reward = torch.clamp(reward, min=0.0)

        # --- terminations ----------------------------------------------------------------------------------
        terminal = (contact_force[:, self.termination_mask] > cfg.termination_force_n).any(-1)
        # Per-env results of this step, for evaluation (umi wbc eval).
        self.step_pos_err_m, self.step_orn_err_rad, self.step_contact_force_n = pos_err, orn_err, contact_force
        finite = torch.isfinite(self.qpos).all(-1) & torch.isfinite(self.qvel).all(-1)
        self.nan_resets += int((~finite).sum())
        reward = torch.where(finite, reward, torch.zeros_like(reward))
        time_out = self.episode_length_buf >= self.max_episode_length
        dones = terminal | time_out | ~finite
        self.err_ema = (1 - cur.ema_rate) * self.err_ema + cur.ema_rate * torch.stack(
            (torch.nan_to_num(pos_err, nan=1.0).mean(), torch.nan_to_num(orn_err, nan=1.0).mean()))
        log.update({"/track/pos_err_m": pos_err.mean(), "/track/orn_err_rad": orn_err.mean(),
                    "/curriculum/sigma_pos_m2": sigma_pos, "/curriculum/sigma_orn_rad": sigma_orn,
                    "/episode/terminated": terminal.float().mean(), "/episode/nan_resets": float(self.nan_resets)})

        # --- perturbations (pushes, transports) and resets -----------------------------------------------
        changed = self._perturb(t_now)
        reset_ids = dones.nonzero(as_tuple=False).squeeze(-1)
        if reset_ids.numel():
            self._step_curriculum()
            self._reset(reset_ids)
        if reset_ids.numel() or changed:
            self._forward_positions(reset_ids)
        self._obs = self._compute_obs()
        return self._obs, reward, dones, {"time_outs": time_out, "log": log}

    # --- resets, randomisation, perturbations ------------------------------------------------------------
    def _uniform(self, shape, lo, hi) -> torch.Tensor:
        return torch.rand(shape, generator=self._gen, device=self.device) * (hi - lo) + lo

    def _normal(self, shape, std) -> torch.Tensor:
        return torch.randn(shape, generator=self._gen, device=self.device) * torch.as_tensor(std, device=self.device)

    def reset_all(self) -> None:
        ids = torch.arange(self.num_envs, device=self.device)
        self._reset(ids)
        self._forward_positions(ids)
        self._obs = self._compute_obs()

    def _reset(self, ids: torch.Tensor) -> None:
        cfg, dr = self.cfg, self.cfg.randomisation
        k = ids.numel()
        nj = self.num_actions
        qpos = self.home_qpos.repeat(k, 1)
        qpos[:, 0:3] = torch.tensor(cfg.base_start_m, device=self.device)
        spread = (self.q_hi - self.q_lo) * dr.init_joint_range_frac
        if dr.enabled:
            qpos[:, 0:2] += self._uniform((k, 2), -dr.init_xy_m, dr.init_xy_m)
            qpos[:, 3:7] = quat_from_yaw(self._uniform((k,), -dr.init_yaw_rad, dr.init_yaw_rad))
            qpos[:, 7:] += self._uniform((k, nj), -1.0, 1.0) * spread
        qpos[:, 7:] = torch.clamp(qpos[:, 7:], self.q_lo, self.q_hi)
        self.qpos[ids] = qpos
        self.qvel[ids] = 0.0
        self.episode_length_buf[ids] = 0
        self.action[ids] = 0.0
        self.last_action[ids] = 0.0
        self.action_hist[:, ids] = 0.0
        self.task_offset[ids] = torch.eye(4, device=self.device)
        self.traj_id[ids] = torch.randint(0, len(self.traj), (k,), generator=self._gen, device=self.device)
        for name in self._nominal:
            getattr(self, name)[ids] = self._nominal[name][ids]
        self.kp_ratio[ids] = 1.0
        self.kd_ratio[ids] = 1.0
        if dr.enabled:
            fr = self._uniform((k, 1), *dr.friction_range)
            self.geom_friction[ids.unsqueeze(-1), self.dr_geoms, 0] = fr
            nb = self.dr_bodies.numel()
            self.body_mass[ids.unsqueeze(-1), self.dr_bodies] += self._uniform((k, nb), -dr.added_mass_kg,
                                                                                dr.added_mass_kg)
            self.body_ipos[ids.unsqueeze(-1), self.dr_bodies] += self._uniform((k, nb, 3), -dr.com_offset_m,
                                                                                dr.com_offset_m)
            self.kp_ratio[ids] = self._uniform((k, nj), *dr.kp_ratio)
            self.kd_ratio[ids] = self._uniform((k, nj), *dr.kd_ratio)
            self.dof_damping[ids, 6:] = self._uniform((k, nj), *dr.joint_damping)
            self.dof_frictionloss[ids, 6:] = self._uniform((k, nj), *dr.joint_friction)
        self.kp[ids] = self.kp_nominal * self.kp_ratio[ids]
        self.kd[ids] = self.kd_nominal * self.kd_ratio[ids]

    def _perturb(self, t_now: torch.Tensor) -> bool:
        dr = self.cfg.randomisation
        if not dr.enabled:
            return False
        changed = False
        ids = self._due(dr.push_every_s) if dr.pushes else None
        if ids is not None and ids.numel():
            k = ids.numel()
            self.qvel[ids, 0:2] += self._uniform((k, 2), -dr.push_linear_mps, dr.push_linear_mps)
            w_world = torch.zeros(k, 3, device=self.device)
            w_world[:, :] = self._uniform((k, 3), -dr.push_angular_radps, dr.push_angular_radps)
            rot = quat_to_mat(self.qpos[ids, 3:7])
            self.qvel[ids, 3:6] += (rot.transpose(-1, -2) @ w_world.unsqueeze(-1)).squeeze(-1)
            changed = True
        ids = self._due(dr.transport_every_s) if dr.transports else None
        if ids is not None and ids.numel():
            k = ids.numel()
            # The robot appears moved by a random rigid motion about its base (an odometry jump): the targets
            # move by the inverse, so the task frame jumps while the physics goes on untouched.
            d_pos = self._normal((k, 3), dr.transport_pos_std_m)
            e = self._normal((k, 3), dr.transport_euler_std_rad)
            rot = quat_to_mat(quat_from_euler_xyz(e[:, 0], e[:, 1], e[:, 2]))
            base = self.qpos[ids, 0:3]
            move = se3(rot, base + d_pos - (rot @ base.unsqueeze(-1)).squeeze(-1))
            self.task_offset[ids] = invert_se3(move) @ self.task_offset[ids]
        return changed

    def _due(self, every_s: float) -> torch.Tensor:
        """Envs whose episode has just completed another ``every_s`` (pushes, transports)."""
        steps = self.episode_length_buf
        every = max(1, round(every_s / self.dt))
        return ((steps % every == 0) & (steps > 0)).nonzero(as_tuple=False).squeeze(-1)

    def curriculum_state(self) -> dict:
        """What a checkpoint must carry besides the networks for a resumed run to go on where it stopped."""
        return {"sigma_level": list(self.sigma_level), "err_ema": self.err_ema.tolist()}

    def set_curriculum_state(self, state: dict) -> None:
        self.sigma_level = [int(v) for v in state["sigma_level"]]
        self.err_ema = torch.tensor(state["err_ema"], dtype=torch.float32, device=self.device)

    def _step_curriculum(self) -> None:
        cur = self.cfg.curriculum
        for axis, thresholds, sigmas in ((0, cur.pos_thresholds_m, cur.pos_sigmas_m2),
                                         (1, cur.orn_thresholds_rad, cur.orn_sigmas_rad)):
            level = self.sigma_level[axis]
            if level + 1 < len(sigmas) and float(self.err_ema[axis]) < thresholds[level + 1]:
                self.sigma_level[axis] = level + 1


__all__ = ["WbcEnv"]
