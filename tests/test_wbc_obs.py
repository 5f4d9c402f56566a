"""The WBC observation builder (shared by training and runtime) and the reward terms, on hand-made states."""

from __future__ import annotations

import math

import pytest
import torch

from umi_robots import load_spec
from umi_wbc.geometry import quat_from_yaw, quat_to_mat, se3
from umi_wbc.obs import LayoutMismatch, ObsLayout, build_actor_obs, projected_gravity
from umi_wbc.train import terms

SPEC = load_spec()


def layout(**kw) -> ObsLayout:
    return ObsLayout(SPEC.joint_names, SPEC.default_joint_pos_rad, **kw)


def _obs(lay: ObsLayout, targets: torch.Tensor, tcp: torch.Tensor, base: torch.Tensor | None = None):
    n = SPEC.n_joints
    q0 = torch.tensor(SPEC.default_joint_pos_rad)
    return build_actor_obs(lay, q0.unsqueeze(0), torch.zeros(1, n), torch.tensor([[1.0, 0, 0, 0]]), torch.zeros(1, 3),
                           tcp, base if base is not None else torch.eye(4).unsqueeze(0), targets, torch.zeros(1, n), q0)


def test_layout_is_the_papers_132_values_and_round_trips():
    lay = layout()
    assert lay.dim == 132 and lay.n_targets == 8
    assert [name for name, _ in lay.terms()] == ["joint_pos", "joint_vel", "gravity", "ang_vel", "target_pos",
                                                 "target_rot6d", "last_action"]
    again = ObsLayout.from_dict(lay.to_dict())
    again.check_compatible(lay)
    with pytest.raises(LayoutMismatch, match="target_times_s"):
        layout(target_times_s=(0.02, 0.04, 0.06, 1.0)).check_compatible(lay)  # the official code's mismatch (#27)


def test_targets_are_relative_to_the_current_tcp():
    lay = layout()
    tcp = se3(quat_to_mat(quat_from_yaw(torch.tensor([0.7]))), torch.tensor([[0.3, -0.2, 0.5]]))
    # Targets exactly at the TCP: zero relative position, identity rotation (rot6d = rows (1,0,0), (0,1,0)).
    obs = _obs(lay, tcp.unsqueeze(1).repeat(1, 8, 1, 1), tcp)[0]
    sl = dict(zip([n for n, _ in lay.terms()], torch.split(obs, [s for _, s in lay.terms()]), strict=True))
    assert sl["target_pos"].abs().max() < 1e-6
    assert sl["target_rot6d"].reshape(8, 6) == pytest.approx(torch.tensor([[1.5, 0, 0, 0, 1.5, 0]] * 8), abs=1e-6)
    assert sl["joint_pos"].abs().max() == 0 and sl["gravity"] == pytest.approx(torch.tensor([0, 0, -1.0]))
    # 10 cm ahead along the TCP's own x axis reads (1, 0, 0) after the x10 scale, whatever the TCP's yaw.
    ahead = tcp.clone()
    ahead[:, :3, 3] += tcp[:, :3, 0] * 0.1
    obs = _obs(lay, ahead.unsqueeze(1).repeat(1, 8, 1, 1), tcp)[0]
    assert obs[42:45] == pytest.approx(torch.tensor([1.0, 0, 0]), abs=1e-5)


def test_body_frame_ablation_expresses_targets_from_the_base_unscaled():
    lay = layout(target_frame="body", target_times_s=(0.0,))
    assert lay.dim == 60 + 9
    base = se3(torch.eye(3).unsqueeze(0), torch.tensor([[1.0, 2.0, 0.3]]))
    target = se3(torch.eye(3).unsqueeze(0), torch.tensor([[1.5, 2.0, 0.8]]))
    obs = _obs(lay, target.unsqueeze(1), tcp=target, base=base)[0]
    assert obs[42:45] == pytest.approx(torch.tensor([0.5, 0.0, 0.5]), abs=1e-6)


def test_projected_gravity():
    tilt = torch.tensor([[math.cos(0.25), math.sin(0.25), 0.0, 0.0]])  # 0.5 rad roll
    g = projected_gravity(tilt)[0]
    assert g == pytest.approx(torch.tensor([0.0, -math.sin(0.5), -math.cos(0.5)]), abs=1e-6)


def _state(**kw) -> terms.StepState:
    n, z = SPEC.n_joints, torch.zeros(1, SPEC.n_joints)
    base = dict(q_rad=torch.tensor(SPEC.default_joint_pos_rad).unsqueeze(0), dq_radps=z, dq_prev_radps=z, tau_nm=z,
                action=z, last_action=z, base_pos_m=torch.tensor([[0, 0, 0.35]]),
                gravity_body=torch.tensor([[0, 0, -1.0]]), pos_err_m=torch.zeros(1), orn_err_rad=torch.zeros(1),
                foot_force_n=torch.full((1, 4), 46.0), foot_xy_m=torch.zeros(1, 4, 2), hip_xy_m=torch.zeros(1, 4, 2),
                contact_force_n=torch.zeros(1, 20), policy_dt_s=0.02)
    base.update(kw)
    assert n == 18
    return terms.StepState(**base)


def test_reward_terms_on_hand_made_states():
    s = _state()
    assert terms.pose_reaching(s, 0.1, 0.5).item() == pytest.approx(1.0)  # zero error: the maximum
    # e_pos = 0.1 m, sigma 0.01 m^2: exp(-1); e_orn = 0.5 rad, sigma 0.5 rad: exp(-1) more
    assert terms.pose_reaching(_state(pos_err_m=torch.tensor([0.1])), 0.01, 0.5).item() == pytest.approx(math.exp(-1))
    both = _state(pos_err_m=torch.tensor([0.1]), orn_err_rad=torch.tensor([0.5]))
    assert terms.pose_reaching(both, 0.01, 0.5).item() == pytest.approx(math.exp(-2))
    # With a coarse kernel (half of the reward, sigmas 0.05 m^2 and 1 rad): still 1 at zero error; at 10 cm,
    # where the fine kernel at 0.002 m^2 pays exp(-5), the coarse half pays exp(-0.2).
    coarse = {"coarse_frac": 0.5, "coarse_sigma_pos_m2": 0.05, "coarse_sigma_orn_rad": 1.0}
    assert terms.pose_reaching(s, 0.002, 0.25, **coarse).item() == pytest.approx(1.0)
    far = _state(pos_err_m=torch.tensor([0.1]))
    assert terms.pose_reaching(far, 0.002, 0.25, **coarse).item() == pytest.approx(
        0.5 * math.exp(-5) + 0.5 * math.exp(-0.2))
    lo, hi = torch.tensor(SPEC.joint_range_rad).T
    assert terms.joint_limit(s, lo, hi, 0.9).item() == 0.0
    q = s.q_rad.clone()
    q[0, 1] = lo[1] + (hi[1] - lo[1]) * 0.99  # FL thigh at 99 % of its range: past the 90 % soft limit
    assert terms.joint_limit(_state(q_rad=q), lo, hi, 0.9).item() > 0.0
    assert terms.root_height(s, 0.35).item() == 0.0
    assert terms.even_mass(s).item() == pytest.approx(0.0)
    assert terms.even_mass(_state(foot_force_n=torch.zeros(1, 4))).item() == 100.0  # all feet in the air
    assert terms.feet_under_hips(s, 0.5).item() == 0.0
    assert terms.collision(_state(contact_force_n=torch.tensor([[0.0] * 19 + [5.0]])), 0.1).item() == 1.0
    assert terms.orientation(s).item() == 0.0


def test_remaining_terms_pinned():
    n = SPEC.n_joints
    one = torch.ones(1, n)
    assert terms.joint_torque(_state(tau_nm=2 * one)).item() == pytest.approx(4.0 * n)
    # (dq - dq_prev) / dt = 0.02 / 0.02 = 1 rad/s^2 on every joint.
    assert terms.joint_acc(_state(dq_radps=0.02 * one)).item() == pytest.approx(1.0 * n)
    assert terms.action_rate(_state(action=one, last_action=0.5 * one)).item() == pytest.approx(0.25 * n)
    q = torch.tensor(SPEC.default_joint_pos_rad).unsqueeze(0).clone()
    j1, j5 = SPEC.joint_names.index("joint1"), SPEC.joint_names.index("joint5")
    q[0, j1], q[0, j5] = 0.5, -0.2
    assert terms.body_ee_alignment(_state(q_rad=q), torch.tensor([j1, j5])).item() == pytest.approx(0.29)
    assert terms.root_height(_state(base_pos_m=torch.tensor([[0, 0, 0.25]])), 0.35).item() == pytest.approx(0.01)
    feet = torch.zeros(1, 4, 2)
    feet[0, 0, 0] = 0.5  # one foot 0.5 m from under its hip
    assert terms.feet_under_hips(_state(foot_xy_m=feet), 0.5).item() == pytest.approx(1 - math.exp(-1))
    tilted = torch.tensor([[0.6, 0.0, -0.8]])
    assert terms.orientation(_state(gravity_body=tilted)).item() == pytest.approx(0.36)


def test_quat_to_mat_agrees_with_mujoco_and_normalises():
    import mujoco
    import numpy as np

    q = torch.randn(200, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    q = q / q.norm(dim=-1, keepdim=True)
    ref = np.zeros((200, 9))
    for i, qi in enumerate(q.numpy()):
        mujoco.mju_quat2Mat(ref[i], qi)
    ref = torch.from_numpy(ref).reshape(200, 3, 3)
    assert (quat_to_mat(q) - ref).abs().max() < 1e-12
    assert (quat_to_mat(2.5 * q) - ref).abs().max() < 1e-12  # a scaled quaternion is the same rotation
    assert (projected_gravity(q) + ref[:, 2, :]).abs().max() < 1e-12
