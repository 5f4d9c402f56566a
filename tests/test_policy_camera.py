"""The camera encoder of the diffusion policy (issue 6, items 1, 2 and 4), with random weights, small enough for
a test: the built-in small CNN everywhere, and a timm backbone where timm imports (the GPU machine, a desktop
install). On our CPU CI machines timm cannot import (their package mirror holds torchvision only as CUDA builds:
see tests/test_policy_model.py), so the timm cases are skipped there, with that reason.

On the GPU machine: ``python -m pytest -q tests/test_policy_camera.py`` (tools/device/policy_job.py's docstring
says how to install what it needs)."""

from __future__ import annotations

import pytest
import torch

from umi_policy.bench import example_obs, random_policy
from umi_policy.diffusion import SMALL_CNN, DiffusionPolicy, PolicyConfig, PolicyConfigError
from umi_policy.fast import Sampler
from umi_policy.umi_ckpt import load_policy, read_checkpoint, save_checkpoint, umi_config

try:  # timm's import can fail with an ImportError or, under a mismatched torchvision, a RuntimeError
    import timm
    NO_TIMM = None
except Exception as exc:  # noqa: BLE001
    timm, NO_TIMM = None, f"timm does not import here ({type(exc).__name__}: {exc})"
needs_timm = pytest.mark.skipif(NO_TIMM is not None, reason=NO_TIMM or "")


DEVICE = "cuda:0" if torch.cuda.is_available() else "cpu"
ENCODER = "resnet18"  # a CNN: the spatial-mean feature; the ViT (CLS token) path is the bench's
# (encoder, its feature size): the built-in one runs everywhere, timm's where it imports.
ENCODERS = [pytest.param((SMALL_CNN, 256), id=SMALL_CNN), pytest.param((ENCODER, 512), id=ENCODER, marks=needs_timm)]


def camera_policy(encoder: str = ENCODER, px: int = 96, **kw) -> DiffusionPolicy:
    cfg = PolicyConfig(rgb_keys=("camera0_rgb",), encoder=encoder, image_size_px=px, horizon=16,
                       down_dims=(32, 64), diffusion_step_embed_dim=16, kernel_size=3, n_groups=4, **kw)
    return random_policy(cfg).to(DEVICE)


@pytest.mark.parametrize("encoder", ENCODERS)
def test_the_image_feature_conditions_the_actions(encoder):
    name, feature_dim = encoder
    policy = camera_policy(name).eval()
    assert policy.obs_encoder.image_feature_dim == feature_dim  # the last stage's channels, spatially averaged
    obs = example_obs(policy)
    a = policy.predict_action(obs, generator=torch.Generator(DEVICE).manual_seed(3))
    obs["camera0_rgb"] = torch.rand_like(obs["camera0_rgb"])
    b = policy.predict_action(obs, generator=torch.Generator(DEVICE).manual_seed(3))
    assert a.shape == (1, 16, 10) and torch.isfinite(a).all()
    assert (a - b).abs().max() > 1e-4  # another image, another action (same noise)


@pytest.mark.parametrize("encoder", ENCODERS)
def test_training_through_the_encoder_lowers_the_loss(encoder):
    policy = camera_policy(encoder[0]).train()
    g = torch.Generator(DEVICE).manual_seed(1)
    obs = {k: v.repeat(8, *([1] * (v.dim() - 1))) for k, v in example_obs(policy).items()}
    obs["camera0_rgb"] = torch.rand(obs["camera0_rgb"].shape, generator=g, device=DEVICE)
    action = torch.rand(8, 16, 10, generator=g, device=DEVICE) - 0.5
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-3)

    def loss_at(seed: int) -> float:
        with torch.no_grad():
            return float(policy.compute_loss(obs, action, generator=torch.Generator(DEVICE).manual_seed(seed)))

    before = sum(loss_at(s) for s in range(4))
    encoder_before = next(policy.obs_encoder.parameters()).detach().clone()
    for step in range(200):
        opt.zero_grad()
        policy.compute_loss(obs, action, generator=torch.Generator(DEVICE).manual_seed(100 + step)).backward()
        opt.step()
    assert sum(loss_at(s) for s in range(4)) < 0.7 * before
    assert not torch.equal(encoder_before, next(policy.obs_encoder.parameters()))  # the encoder is trained too


@pytest.mark.parametrize("encoder", ENCODERS)
def test_a_umi_checkpoint_with_a_camera_round_trips(tmp_path, encoder):
    policy = camera_policy(encoder[0]).eval()
    cfg = umi_config(policy.cfg, down_sample_steps=5, task="toss", executed_steps=8, frequency_hz=12.0)
    path = save_checkpoint(tmp_path / "camera.ckpt", policy.cpu(), cfg)
    ckpt = read_checkpoint(path)
    assert ckpt.policy_cfg.rgb_keys == ("camera0_rgb",) and ckpt.policy_cfg.encoder == encoder[0]
    assert ckpt.policy_cfg.image_size_px == 96
    assert any(k.startswith("obs_encoder.key_model_map.camera0_rgb.") for k in ckpt.state_dicts["model"])
    loaded = load_policy(path, ema=False).to(DEVICE).eval()
    policy.to(DEVICE)
    obs = example_obs(policy)
    obs["camera0_rgb"] = torch.rand_like(obs["camera0_rgb"])
    ref = policy.predict_action(obs, generator=torch.Generator(DEVICE).manual_seed(5))
    out = loaded.predict_action(obs, generator=torch.Generator(DEVICE).manual_seed(5))
    assert torch.allclose(out, ref, atol=1e-5)


@needs_timm
def test_pretrained_encoder_weights_come_from_a_local_file_only(tmp_path):
    missing = tmp_path / "resnet18.safetensors"
    with pytest.raises(PolicyConfigError, match=r"resnet18\.safetensors.*not on disk.*nothing is downloaded"):
        camera_policy(encoder_weights=str(missing))
    weights = {k: torch.randn_like(v) if v.is_floating_point() else v
               for k, v in timm.create_model(ENCODER, pretrained=False).state_dict().items()}
    torch.save(weights, tmp_path / "resnet18.pth")
    policy = camera_policy(encoder_weights=str(tmp_path / "resnet18.pth"))
    got = policy.obs_encoder.key_model_map["camera0_rgb"].state_dict()
    assert torch.equal(got["conv1.weight"].cpu(), weights["conv1.weight"])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="a CUDA graph needs a GPU")
@pytest.mark.parametrize("encoder", ENCODERS)
def test_the_cuda_graph_replays_the_eager_sampler(encoder):
    policy = camera_policy(encoder[0]).eval()
    obs = example_obs(policy)
    eager, graph = Sampler(policy, obs), Sampler(policy, obs, graph=True)
    for k in range(3):  # new observations each time: the graph reads them from its static inputs
        obs = {key: torch.rand_like(v) for key, v in obs.items()}
        a = eager(obs, torch.Generator(DEVICE).manual_seed(k))
        b = graph(obs, torch.Generator(DEVICE).manual_seed(k))
        assert torch.allclose(a, b, atol=1e-4), float((a - b).abs().max())


@pytest.mark.skipif(not torch.cuda.is_available(), reason="a CUDA graph needs a GPU")
def test_a_compiled_sampler_builds_over_a_policy_that_never_sampled():
    # The server's path: a freshly loaded policy straight into the compiled graph. compiled_copy deep-copies the
    # policy, so the DDIM steps must be set on the copy's scheduler (an H100 run of the server failed on exactly
    # this: "Number of inference steps is 'None'"), not the original's, which the eager sampler had set before.
    policy = camera_policy(SMALL_CNN).eval()
    obs = example_obs(policy)
    compiled = Sampler(policy, obs, graph=True, compiled=True, tf32=True)
    a = compiled(obs, torch.Generator(DEVICE).manual_seed(0))
    assert a.shape == (1, policy.cfg.horizon, policy.cfg.action_dim) and torch.isfinite(a).all()
