"""`umi wbc eval`: an exported controller under the paper's evaluation protocol (Table 1).

Each of N episodes runs in its own environment for 17 s (config.eval_config): full domain randomisation, no
pushes or transports, init noise +-5 cm / +-0.1 rad yaw / joints within 5 %, 10 ms pose latency. Errors are
averaged over every step of every episode while it lasts; an episode survives when it reaches 17 s with no
terminal contact (any contact other than the feet or the gripper, > 1 N). Power: sum |tau| * Kt * V with the
official constants (robot spec), averaged over the steps. The *_episode_std keys are the spread of the
per-episode means.

Where the error comes from: ``pos_bias_cm`` is the mean signed error (TCP - target, task frame x, y, z), and
``pos_err_cm_by_target_speed`` the error over the steps in each band of the target's speed (m/s), with the
share of steps in it: a steady offset shows as a bias and as error where the target stands still; lag and
dynamics as error that grows with speed. ``pos_err_cm_by_segment`` (generated sets, whose trajectories carry
the same named events: a toss's grasp, wind-up, throw, release...) splits the error by the part of the motion
between two events, from the episode's start to its end, with the share of the total error each part carries;
``orn_err_deg_by_segment`` the same for the orientation error.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch

from umi_robots import load_spec
from umi_traj.trajset import TrajectorySet
from umi_wbc.controller import load_controller
from umi_wbc.train.config import eval_config
from umi_wbc.train.env import WbcEnv

# Bands of the target's speed for the error breakdown, m/s (holding still, slow motion, moving, a toss's throw).
TARGET_SPEED_BANDS_MPS = (0.0, 0.1, 0.5, 1.5, math.inf)
# A step is settled when the target lies within SETTLED_WITHIN_M of its current place over the whole window
# (sampled every SETTLED_STEP_S): nothing to catch up with or to anticipate, so the error left there is the
# controller's static precision. The window is the trajectory's, not the controller's preview, so that
# variants with other target times (no_preview) are judged on the same steps.
SETTLED_WINDOW_S, SETTLED_STEP_S, SETTLED_WITHIN_M = (-0.1, 1.0), 0.05, 0.002


def _segments(trajectories: TrajectorySet, device) -> tuple[list[str], torch.Tensor] | None:
    """The parts of the motion between a set's named events: (labels, (K, E) event times); None when the
    trajectories carry no events or not the same ones in the same order (an imported set, a mixed one)."""
    infos = trajectories.meta.get("trajectories") or []
    if len(infos) != len(trajectories):
        return None
    orders = [sorted(info.get("events_s", {}).items(), key=lambda kv: kv[1]) for info in infos]
    names = [name for name, _ in orders[0]]
    if not names or any([name for name, _ in order] != names for order in orders):
        return None
    points = ["start", *(name.removesuffix("_s") for name in names), "end"]
    labels = [f"{a}-{b}" for a, b in zip(points[:-1], points[1:], strict=True)]
    return labels, torch.tensor([[t for _, t in order] for order in orders], device=device)


TRAIN_PROVENANCE = ("variant", "iterations", "env_steps", "train_wall_s", "trajectories", "resumed_from", "checkpoint",
                    "init_from", "critic_warmup_iterations")


def evaluate(controller_dir: str | Path, trajectories: str | Path, episodes: int = 500, device: str = "cpu",
             seed: int = 1, episode_s: float = 17.0, randomise: bool = True, progress=None,
             action_noise_std: float = 0.0, on_step=None) -> dict:
    """``randomise=False``: the nominal robot from the nominal start (no domain randomisation, no initial noise):
    the controller's own precision, without what drawn gains, masses, friction and start poses add.
    ``action_noise_std``: Gaussian noise of this std (in action units, before the action scale) added to every
    action, as PPO's rollouts sample it: the controller as it was trained, not as it is deployed (its mean);
    a run's last std is ``action_std`` in its metrics.jsonl (one value for all joints here).
    ``on_step(k, env)``: called after each env step k (from 0), for a look at the env's state
    (tools/fall_contacts.py)."""
    spec = load_spec()
    ctrl = load_controller(controller_dir, spec)
    policy = ctrl.policy.to(device)
    cfg = eval_config(episodes, ctrl.layout.target_times_s, ctrl.layout.target_frame, episode_s=episode_s, seed=seed)
    cfg.randomisation.enabled = randomise
    trajset = TrajectorySet.load(trajectories)
    generator = trajset.meta.get("generator")
    generator = generator if isinstance(generator, dict) else None
    env = WbcEnv(cfg, trajset.pack_torch(device), device=device)
    # Episode i follows trajectory i (cycling where there are more episodes than trajectories): 500 episodes on
    # 500 held-out tosses cover each once, where random draws would leave 37 % of them out.
    env.reset_all(torch.arange(episodes, device=env.device) % len(trajset))
    segments = _segments(trajset, env.device)
    if segments is not None:
        seg_labels, set_event_times_s = segments
        # Every episode starts together; one that ends early stops counting, so its first trajectory is the one.
        event_times_s = set_event_times_s[env.traj_id]  # (N, E)
        seg_err = torch.zeros(event_times_s.shape[1] + 1, device=env.device)
        seg_orn = torch.zeros_like(seg_err)
        seg_steps = torch.zeros_like(seg_err)
    counted = torch.tensor(env.model.survival_mask, device=env.device)
    kt = torch.tensor(spec.power_kt, device=env.device)
    alive = torch.ones(episodes, dtype=torch.bool, device=env.device)
    pos_sum = torch.zeros(episodes, device=env.device)
    orn_sum = torch.zeros(episodes, device=env.device)
    power_sum = torch.zeros(episodes, device=env.device)
    steps = torch.zeros(episodes, device=env.device)
    fell_at_step = torch.full((episodes,), -1, dtype=torch.long, device=env.device)  # -1: survived
    fell_body = torch.full((episodes,), -1, dtype=torch.long, device=env.device)  # -1: no counted contact
    episode_traj = env.traj_id.clone()  # each episode's trajectory (a reset after a fall draws another)
    bias_sum = torch.zeros(3, device=env.device)
    bands = torch.tensor(TARGET_SPEED_BANDS_MPS, device=env.device)
    band_err = torch.zeros(len(bands) - 1, device=env.device)
    band_steps = torch.zeros(len(bands) - 1, device=env.device)
    settled_err, settled_steps = torch.zeros((), device=env.device), torch.zeros((), device=env.device)
    settled_bias = torch.zeros(3, device=env.device)
    window_s = torch.arange(SETTLED_WINDOW_S[0], SETTLED_WINDOW_S[1] + 1e-9, SETTLED_STEP_S, device=env.device)
    prev_target = None
    noise = torch.Generator(device=env.device).manual_seed(seed)
    obs = env.get_observations()
    for k in range(env.max_episode_length):
        with torch.inference_mode():
            action = policy(obs["actor"])
        if action_noise_std > 0.0:
            action = action + action_noise_std * torch.randn(action.shape, generator=noise, device=env.device)
        obs, _, dones, _ = env.step(action.clone())
        if on_step is not None:
            on_step(k, env)
        pos_sum += torch.where(alive, env.step_pos_err_m, 0.0)
        orn_sum += torch.where(alive, env.step_orn_err_rad, 0.0)
        power_sum += torch.where(alive, (env.ctrl.abs() * kt).sum(-1) * spec.power_voltage_v, 0.0)
        steps += alive.float()
        target = env.step_target_pos_m.clone()
        offset = env.step_tcp_pos_m - target
        bias_sum += torch.where(alive.unsqueeze(-1), offset, 0.0).sum(0)
        if prev_target is not None:
            speed = (target - prev_target).norm(dim=-1) / env.dt
            band = (torch.bucketize(speed, bands, right=True) - 1).clamp(0, len(band_err) - 1)
            band_err.index_add_(0, band, torch.where(alive, env.step_pos_err_m, 0.0))
            band_steps.index_add_(0, band, alive.float())
        prev_target = target
        settled = alive & ((env.target_pos_at_m(window_s) - target.unsqueeze(1)).norm(dim=-1).amax(-1)
                           < SETTLED_WITHIN_M)
        settled_err += torch.where(settled, env.step_pos_err_m, 0.0).sum()
        settled_bias += torch.where(settled.unsqueeze(-1), offset, 0.0).sum(0)
        settled_steps += settled.sum()
        if segments is not None:
            seg = (event_times_s <= (k + 1) * env.dt).sum(-1)
            seg_err.index_add_(0, seg, torch.where(alive, env.step_pos_err_m, 0.0))
            seg_orn.index_add_(0, seg, torch.where(alive, env.step_orn_err_rad, 0.0))
            seg_steps.index_add_(0, seg, alive.float())
        # Nothing in this loop waits for the device (no boolean index, no tensor from host data), as in the env.
        was_alive = alive.clone()
        over = (env.step_contact_force_n > cfg.termination_force_n) & counted
        touched = over.any(-1)
        alive &= ~touched
        if k < env.max_episode_length - 1:  # an env done before the last step (terminal, a NaN reset) did not survive
            alive &= ~dones
        ended = was_alive & ~alive
        fell_at_step = torch.where(ended, k, fell_at_step)
        # The body whose contact ended it: the strongest counted one over the threshold (-1: none, a NaN reset).
        strongest = torch.where(over, env.step_contact_force_n, -1.0).argmax(-1)
        fell_body = torch.where(ended, torch.where(touched, strongest, -1), fell_body)
        if progress is not None:
            progress(k + 1, env.max_episode_length)
    n = steps.sum().clamp(min=1)
    if segments is not None:  # the part each fallen episode stopped in, from its step, as the loop counts parts
        fell_seg = (event_times_s <= ((fell_at_step + 1) * env.dt).unsqueeze(-1)).sum(-1)
        seg_falls = torch.bincount(fell_seg[fell_at_step >= 0], minlength=len(seg_labels))
    per_episode = {  # each episode's mean over its steps: the spread that a few-episode check compares against
        "pos_err_cm": pos_sum / steps.clamp(min=1) * 100.0,
        "orn_err_deg": orn_sum / steps.clamp(min=1) * 180.0 / math.pi,
        "power_w": power_sum / steps.clamp(min=1),
    }
    spread = {f"{k}_episode_std": float(v.std()) if episodes > 1 else 0.0 for k, v in per_episode.items()}
    return {
        "pos_err_cm": float(pos_sum.sum() / n * 100.0),
        "orn_err_deg": float(orn_sum.sum() / n * 180.0 / math.pi),
        "survival_pct": float(alive.float().mean() * 100.0),
        "power_w": float(power_sum.sum() / n),
        **spread,
        "pos_bias_cm": [round(float(v), 3) for v in bias_sum / n * 100.0],
        "pos_err_cm_by_target_speed": {
            f"{lo:g}-{hi:g}": {"steps_pct": float(c / band_steps.sum().clamp(min=1) * 100.0),
                               "pos_err_cm": float(e / c * 100.0) if c > 0 else None}
            for lo, hi, e, c in zip(TARGET_SPEED_BANDS_MPS[:-1], TARGET_SPEED_BANDS_MPS[1:], band_err.tolist(),
                                    band_steps.tolist(), strict=True)},
        # Where the target stands still over SETTLED_WINDOW_S: error and mean offset, share of all steps.
        "settled": {"steps_pct": float(settled_steps / n * 100.0),
                    "pos_err_cm": float(settled_err / settled_steps * 100.0) if settled_steps > 0 else None,
                    "pos_bias_cm": [round(float(v), 3) for v in settled_bias / settled_steps.clamp(min=1) * 100.0]},
        # Per part of the motion between two events: its share of the steps, its error, its share of the error.
        "pos_err_cm_by_segment": None if segments is None else {
            label: {"steps_pct": float(c / n * 100.0), "pos_err_cm": float(e / c * 100.0) if c > 0 else None,
                    "err_share_pct": float(e / pos_sum.sum().clamp(min=1e-12) * 100.0)}
            for label, e, c in zip(seg_labels, seg_err.tolist(), seg_steps.tolist(), strict=True)},
        # How many episodes stopped surviving in each part (a fall, a NaN reset): where survival is lost.
        "falls_by_segment": None if segments is None else {
            label: int(f) for label, f in zip(seg_labels, seg_falls.tolist(), strict=True)},
        # Each episode that did not survive: its trajectory (index in the set), when (s into the episode) and the
        # body whose contact ended it (None: no counted contact, e.g. a NaN reset).
        "fallen_episodes": [{"episode": i, "trajectory": j, "at_s": round((k + 1) * env.dt, 3),
                             "contact": env.model.contact_bodies[b] if b >= 0 else None}
                            for i, (j, k, b) in enumerate(zip(episode_traj.tolist(), fell_at_step.tolist(),
                                                              fell_body.tolist(), strict=True)) if k >= 0],
        # The same parts' orientation error (their shares of the steps are the ones above).
        "orn_err_deg_by_segment": None if segments is None else {
            label: {"orn_err_deg": math.degrees(e / c) if c > 0 else None,
                    "err_share_pct": float(e / orn_sum.sum().clamp(min=1e-12) * 100.0)}
            for label, e, c in zip(seg_labels, seg_orn.tolist(), seg_steps.tolist(), strict=True)},
        "episodes": episodes,
        "trajectory_order": "in turn",  # episode i on trajectory i mod the set's size (before: random draws)
        "randomised": randomise,
        "seed": seed,  # the draws (domain randomisation, start poses): another seed, other episodes of the same set
        "action_noise_std": action_noise_std,
        "episode_s": episode_s,
        "device": device,
        "controller": str(controller_dir),
        "trajectories": str(trajectories),
        # What made the set (umi traj generate's name and version; None for an imported one): an eval is compared
        # only with one on the same version of a generator (tests/test_wbc_default_controller.py).
        "trajectories_generator": {k: generator.get(k) for k in ("name", "version")} if generator else None,
        "nan_resets": env.nan_resets,
        # What the controller records of its training (wbc_job adds the whole training result: train_result).
        "train": {k: ctrl.metadata[k] for k in TRAIN_PROVENANCE if k in ctrl.metadata},
    }
