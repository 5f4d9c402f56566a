"""Reward terms: each a short function of the batched state returning one value per env (before weight and dt).

The names match config.reward_table(); facts/wbc-training.md "Rewards" is the reference for every formula.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class StepState:
    """What the terms read, all (N, ...) tensors on the env's device, after the physics of one policy step."""

    q_rad: torch.Tensor  # (N, 18)
    dq_radps: torch.Tensor
    dq_prev_radps: torch.Tensor
    tau_nm: torch.Tensor
    action: torch.Tensor
    last_action: torch.Tensor
    base_pos_m: torch.Tensor  # (N, 3) world
    gravity_body: torch.Tensor  # (N, 3) projected gravity
    pos_err_m: torch.Tensor  # (N,) |TCP - target now|
    orn_err_rad: torch.Tensor  # (N,)
    foot_force_n: torch.Tensor  # (N, 4)
    foot_xy_m: torch.Tensor  # (N, 4, 2) world
    hip_xy_m: torch.Tensor  # (N, 4, 2) world (thigh joint origins)
    contact_force_n: torch.Tensor  # (N, n_contact_bodies) net contact force norm per non-foot body
    policy_dt_s: float


def pose_reaching(s: StepState, sigma_pos_m2: torch.Tensor, sigma_orn_rad: torch.Tensor, coarse_frac: float = 0.0,
                  coarse_sigma_pos_m2: float = 0.05, coarse_sigma_orn_rad: float = 1.0) -> torch.Tensor:
    # The official code's form exp(-e_pos^2 / s_pos) * exp(-e_orn / s_orn), not the paper's exp(-(e_pos / s_pos +
    # e_orn / s_orn)): the curriculum's thresholds were tuned for it. With the paper's linear position term, an
    # error of 0.39 m already sets s_pos = 0.05 and the reward vanishes (exp(-7.8)) before the policy can reach.
    fine = torch.exp(-(s.pos_err_m.square() / sigma_pos_m2 + s.orn_err_rad / sigma_orn_rad))
    if coarse_frac == 0.0:  # the facts' single kernel
        return fine
    # coarse_frac of the reward from a kernel of fixed, wide sigmas: at the curriculum's last levels the fine
    # kernel pays ~nothing for the 10 cm errors of a toss's fast part (exp(-0.1^2 / 0.002) = 0.7 %), this one
    # keeps a gradient there. Zero error still pays the maximum, 1.
    coarse = torch.exp(-(s.pos_err_m.square() / coarse_sigma_pos_m2 + s.orn_err_rad / coarse_sigma_orn_rad))
    return torch.lerp(fine, coarse, coarse_frac)


def joint_limit(s: StepState, lo: torch.Tensor, hi: torch.Tensor, soft_ratio: float) -> torch.Tensor:
    mid, half = (lo + hi) / 2, (hi - lo) / 2 * soft_ratio
    return (torch.clamp(s.q_rad - (mid + half), min=0) + torch.clamp((mid - half) - s.q_rad, min=0)).sum(-1)


def joint_acc(s: StepState) -> torch.Tensor:
    return (((s.dq_radps - s.dq_prev_radps) / s.policy_dt_s) ** 2).sum(-1)


def joint_torque(s: StepState) -> torch.Tensor:
    return (s.tau_nm ** 2).sum(-1)


def root_height(s: StepState, target_m: float) -> torch.Tensor:
    return (s.base_pos_m[:, 2] - target_m) ** 2


def collision(s: StepState, threshold_n: float) -> torch.Tensor:
    return (s.contact_force_n > threshold_n).float().sum(-1)


def action_rate(s: StepState) -> torch.Tensor:
    return ((s.action - s.last_action) ** 2).sum(-1)


def body_ee_alignment(s: StepState, joint_idx: torch.Tensor) -> torch.Tensor:
    return (s.q_rad[:, joint_idx] ** 2).sum(-1)


def even_mass(s: StepState) -> torch.Tensor:
    total = s.foot_force_n.sum(-1, keepdim=True)
    airborne = total.squeeze(-1) < 1e-3
    share = s.foot_force_n / total.clamp(min=1e-3)
    return torch.where(airborne, torch.full_like(total.squeeze(-1), 100.0), share.std(-1) ** 2)


def feet_under_hips(s: StepState, scale_m: float) -> torch.Tensor:
    d = (s.foot_xy_m - s.hip_xy_m).norm(dim=-1)
    return (1 - torch.exp(-d / scale_m)).sum(-1)


def orientation(s: StepState) -> torch.Tensor:
    return (s.gravity_body[:, :2] ** 2).sum(-1)
