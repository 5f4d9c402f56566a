"""The diffusion policy's parts (issue 6, item 1): U-Net, normaliser, relative pose representation, DDIM, EMA.

The camera encoder needs timm, and timm needs torchvision; this machine's package mirror holds torchvision only
as builds against CUDA torch, which do not load beside our CPU torch 2.13.0. So the policies here are
low-dim-only (UMI's encoder concatenates low-dim keys after the image features; with no camera key it is that
concatenation alone), and the camera encoder is checked here only up to importing timm.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from umi_policy.diffusion import DiffusionPolicy, PolicyConfig, PolicyConfigError, ema_parameters, make_ema
from umi_policy.normalizer import Normalizer
from umi_policy.pose_repr import ROT6D, absolute, from_action, pose_from_rotvec, relative, to_action
from umi_policy.unet import ConditionalUnet1D
from umi_traj.rotations import quat_to_matrix, rot6d_from_matrix

SMALL = {"down_dims": (32, 64), "diffusion_step_embed_dim": 16, "kernel_size": 3, "n_groups": 4}


def test_unet_of_umis_configuration_has_its_size_and_parameter_names():
    # ViT-B/16 CLS tokens (768) of 2 frames + UMI's low-dim obs (3 + 6 + 1 + 6 values, 2 steps each).
    unet = ConditionalUnet1D(10, 2 * 768 + 2 * 16)
    n = sum(p.numel() for p in unet.parameters())
    assert abs(n / 1e6 - 85.5) < 0.1, n  # facts: "U-Net 85.5 M"
    names = set(unet.state_dict())
    for name in ("diffusion_step_encoder.1.weight", "diffusion_step_encoder.3.weight",
                 "down_modules.0.0.blocks.0.block.0.weight", "down_modules.0.0.cond_encoder.1.weight",
                 "down_modules.0.0.residual_conv.weight", "down_modules.0.2.conv.weight",
                 "mid_modules.1.blocks.1.block.1.weight", "up_modules.1.2.conv.weight",
                 "final_conv.0.block.0.weight", "final_conv.1.bias"):
        assert name in names, name  # diffusion_policy's module tree, so UMI checkpoints map by name
    out = unet(torch.randn(3, 16, 10), torch.tensor([0, 10, 49]), torch.randn(3, 2 * 768 + 32))
    assert out.shape == (3, 16, 10)
    with pytest.raises(ValueError, match="multiple of 4"):
        unet(torch.randn(1, 10, 10), 0, torch.randn(1, 2 * 768 + 32))


def test_film_conditioning_changes_the_output():
    unet = ConditionalUnet1D(10, 8, **SMALL)
    x = torch.randn(1, 8, 10)
    a, b = unet(x, 5, torch.zeros(1, 8)), unet(x, 5, torch.ones(1, 8))
    assert (a - b).abs().max() > 1e-4  # the condition reaches the output (scale and bias per channel)


def test_range_normaliser_maps_onto_minus_one_one_and_keeps_identity_dims():
    data = torch.tensor([[0.0, 10.0, 0.5, 3.0], [2.0, 20.0, -0.5, 3.0]])
    norm = Normalizer()
    norm.fit_range("action", data, identity_dims=[2])
    out = norm.normalize("action", data)
    assert out[:, :2].tolist() == [[-1.0, -1.0], [1.0, 1.0]]
    assert out[:, 2].tolist() == [0.5, -0.5]  # identity (a rot6d entry)
    assert out[:, 3].tolist() == [0.0, 0.0]  # a constant dimension is centred, not divided by zero
    assert torch.allclose(norm.unnormalize("action", out), data)
    again = Normalizer()
    again.load_state_dict(norm.state_dict())  # UMI's layout: params_dict.<key>.{scale, offset, input_stats.*}
    assert "params_dict.action.input_stats.max" in norm.state_dict()
    assert torch.allclose(again.normalize("action", data), out)
    with pytest.raises(KeyError, match="no entry 'camera0_rgb'"):
        norm.normalize("camera0_rgb", data)


def test_relative_actions_round_trip_to_absolute_targets():
    rng = np.random.default_rng(1)
    t_cur = pose_from_rotvec(rng.normal(size=3), rng.normal(size=3))
    targets = pose_from_rotvec(rng.normal(size=(16, 3)), rng.normal(size=(16, 3)))
    rel = relative(t_cur, targets)
    assert np.allclose(absolute(t_cur, rel), targets)
    assert np.allclose(relative(t_cur, t_cur), np.eye(4))  # the current pose is the identity
    width = rng.uniform(0.0, 0.08, size=16)
    action = to_action(rel, width)
    assert action.shape == (16, 10)
    pos, quat, w = from_action(action, t_cur)
    assert np.allclose(pos, targets[:, :3, 3]) and np.allclose(w, width)
    assert np.allclose(quat_to_matrix(quat), targets[:, :3, :3])
    # The 6D rotation is the first two rows, as the WBC's torch builder has it.
    from umi_wbc.obs import rot6d

    assert np.allclose(action[:, ROT6D], rot6d(torch.from_numpy(rel[:, :3, :3])).numpy())
    assert np.allclose(rot6d_from_matrix(rel[:, :3, :3]), action[:, ROT6D])


def _toy_policy(seed: int = 0) -> tuple[DiffusionPolicy, dict, torch.Tensor]:
    """A low-dim policy whose action is a function of its observation (so a few steps of training help)."""
    torch.manual_seed(seed)
    cfg = PolicyConfig(rgb_keys=(), low_dim_obs={"robot0_eef_pos": (3, 2)}, horizon=8, **SMALL)
    policy = DiffusionPolicy(cfg)
    g = torch.Generator().manual_seed(seed)
    obs = {"robot0_eef_pos": torch.rand(64, 2, 3, generator=g)}
    action = obs["robot0_eef_pos"][:, -1:, :].repeat(1, 8, 1) * torch.linspace(0, 1, 8).view(1, 8, 1)
    action = torch.cat((action, torch.zeros(64, 8, 6), torch.full((64, 8, 1), 0.04)), dim=-1)
    policy.normalizer.fit_range("robot0_eef_pos", obs["robot0_eef_pos"])
    policy.normalizer.fit_range("action", action, identity_dims=ROT6D)
    return policy, obs, action


def test_ddim_is_configured_as_umi_samples_it():
    policy, _, _ = _toy_policy()
    c = policy.noise_scheduler.config
    assert (c.num_train_timesteps, c.beta_schedule, c.clip_sample, c.set_alpha_to_one, c.prediction_type) == (
        50, "squaredcos_cap_v2", True, True, "epsilon")
    policy.noise_scheduler.set_timesteps(policy.cfg.num_inference_steps)
    assert len(policy.noise_scheduler.timesteps) == 16


def test_training_lowers_the_loss_and_sampling_is_reproducible():
    policy, obs, action = _toy_policy()
    opt = torch.optim.AdamW(policy.parameters(), lr=3e-3)
    ema = make_ema(policy)
    g = torch.Generator().manual_seed(0)
    def held_out_loss() -> float:  # the same noise and timesteps each time: a fair before/after
        with torch.no_grad():
            return float(sum(policy.compute_loss(obs, action, generator=torch.Generator().manual_seed(k))
                             for k in range(8)) / 8)

    first = held_out_loss()
    for _ in range(150):
        loss = policy.compute_loss(obs, action, generator=g)
        opt.zero_grad()
        loss.backward()
        opt.step()
        ema.step(ema_parameters(policy))
    after = held_out_loss()
    print({"loss_before": first, "loss_after": after})
    assert after < 0.5 * first, (first, after)
    a = policy.predict_action(obs, generator=torch.Generator().manual_seed(3))
    b = policy.predict_action(obs, generator=torch.Generator().manual_seed(3))
    assert a.shape == (64, 8, 10) and torch.isfinite(a).all() and torch.equal(a, b)
    # A fresh policy with the saved state dict (normaliser included) samples the same.
    clone, _, _ = _toy_policy(seed=1)
    clone.load_state_dict(policy.state_dict())
    assert torch.allclose(clone.predict_action(obs, generator=torch.Generator().manual_seed(3)), a)
    # EMA weights differ from the trained ones (they lag) and are finite.
    ema.copy_to(ema_parameters(clone))
    diffs = [float((p - q).detach().abs().max()) for p, q in zip(clone.parameters(), policy.parameters(), strict=True)]
    assert max(diffs) > 0 and all(np.isfinite(diffs))


def test_configuration_errors_name_the_setting():
    with pytest.raises(PolicyConfigError, match="horizon 10"):
        DiffusionPolicy(PolicyConfig(rgb_keys=(), horizon=10))
    with pytest.raises(PolicyConfigError, match="not on disk.*nothing is downloaded"):
        DiffusionPolicy(PolicyConfig(encoder_weights="/nonexistent/open_clip_pytorch_model.bin"))


def test_gemm_convolutions_compute_what_the_unets_convolutions_do():
    """umi_policy.fast's inference form of the U-Net (compiled on a GPU): every Conv1d as one GEMM over unfolded
    windows, the same weights; the U-Net's output unchanged to float rounding (kernel 5, stride 2, 1x1 convs)."""
    import copy

    from umi_policy.fast import MatmulConv1d, Sampler, matmul_convs

    torch.manual_seed(0)
    unet = ConditionalUnet1D(10, 32, down_dims=(32, 64, 128)).eval()
    gemm = matmul_convs(copy.deepcopy(unet))
    swapped = [m for m in gemm.modules() if isinstance(m, MatmulConv1d)]
    assert len(swapped) == sum(type(m) is torch.nn.Conv1d for m in unet.modules()) > 20
    assert {m.stride for m in swapped} == {1, 2} and {m.k for m in swapped} == {1, 3, 5}
    x, c = torch.randn(2, 16, 10), torch.randn(2, 32)
    with torch.no_grad():
        a, b = unet(x, torch.tensor([3, 70]), c), gemm(x, torch.tensor([3, 70]), c)
    assert torch.allclose(a, b, atol=1e-5, rtol=1e-5), float((a - b).abs().max())
    policy = DiffusionPolicy(PolicyConfig(rgb_keys=(), horizon=16, down_dims=(32, 64)))
    for option in ("compiled", "tf32"):
        with pytest.raises(ValueError, match="go with graph=True"):
            Sampler(policy, {}, **{option: True})
