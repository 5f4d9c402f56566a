"""The UMI diffusion policy ("DiffusionUnetTimmPolicy", facts/umi-formats.md) as torch modules.

    obs (images (B, T, 3, H, W) in [0, 1], low-dim (B, T, D)) --normalizer--> obs_encoder --> global condition
    noise (B, horizon, 10) --16 DDIM steps of the conditional U-Net--> normalised actions --normalizer--> actions

The module tree is UMI's: ``obs_encoder.key_model_map.<camera key>.*`` (one timm model per camera key),
``model.*`` (umi_policy.unet), ``normalizer.params_dict.<key>.*`` (umi_policy.normalizer), so a UMI checkpoint's
state dict maps onto it by name. The global condition is, as in UMI, each camera's per-frame feature (a ViT's CLS
token; a CNN's spatial mean) over its frames, then each low-dim key flattened over its steps, keys sorted.

Weights are never downloaded: ``encoder_weights`` is a local file (timm's safetensors or a state dict) or None
(random initialisation, e.g. for tests and for loading a full checkpoint).

Besides timm's models, one encoder is built in: ``small_cnn`` (SmallCnn, four strided convolutions, 0.4 M
parameters), for machines where timm cannot import (it needs torchvision; our CPU machines' package mirror holds
only CUDA builds of it) and for simulated scenes: with it a camera policy trains, serves and is tested on a CPU.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from umi_policy.augment import Augmentation
from umi_policy.normalizer import Normalizer
from umi_policy.pose_repr import ACTION_DIM
from umi_policy.unet import ConditionalUnet1D

# UMI normalises images with ImageNet's statistics before the encoder (its imagenet_norm), also for CLIP weights.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class PolicyConfigError(ValueError):
    """The policy cannot be built as configured; the message names the setting and what to do."""


@dataclass
class PolicyConfig:
    # Observations: camera keys (their frames: n_obs_steps) and low-dim keys -> (dimension, steps).
    rgb_keys: tuple[str, ...] = ("camera0_rgb",)
    n_obs_steps: int = 2
    low_dim_obs: dict[str, tuple[int, int]] = field(default_factory=lambda: {
        "robot0_eef_pos": (3, 2), "robot0_eef_rot_axis_angle": (6, 2), "robot0_gripper_width": (1, 2),
        "robot0_eef_rot_axis_angle_wrt_start": (6, 2)})
    image_size_px: int = 224
    encoder: str = "vit_base_patch16_clip_224.openai"  # any timm model name, or SMALL_CNN
    encoder_weights: str | None = None  # a local file; None: random initialisation
    # UMI's image augmentation (umi_policy.augment): a random crop of this fraction of the side and colour jitter
    # in training, the centre crop at inference. None: none (`umi policy train` sets UMI's values).
    crop_ratio: float | None = None
    color_jitter: tuple[float, float, float, float] | None = None
    # Actions and the denoiser.
    action_dim: int = ACTION_DIM
    horizon: int = 16
    down_dims: tuple[int, ...] = (256, 512, 1024)
    kernel_size: int = 5
    n_groups: int = 8
    diffusion_step_embed_dim: int = 128
    cond_predict_scale: bool = True
    # The DDIM scheduler (diffusers), as UMI trains and samples it.
    num_train_timesteps: int = 50
    num_inference_steps: int = 16
    beta_schedule: str = "squaredcos_cap_v2"
    beta_start: float = 0.0001  # (unused by squaredcos_cap_v2; kept as a checkpoint states them)
    beta_end: float = 0.02
    clip_sample: bool = True
    set_alpha_to_one: bool = True
    steps_offset: int = 0


SMALL_CNN = "small_cnn"


class SmallCnn(nn.Sequential):
    """(N, 3, H, W) -> (N, 256, H/16, W/16): four 3x3 stride-2 convolutions, each with GroupNorm (as UMI puts in
    place of BatchNorm) and Mish."""

    def __init__(self, channels: tuple[int, ...] = (32, 64, 128, 256), groups: int = 8):
        layers: list[nn.Module] = []
        c_in = 3
        for c in channels:
            layers += [nn.Conv2d(c_in, c, 3, stride=2, padding=1), nn.GroupNorm(groups, c), nn.Mish()]
            c_in = c
        super().__init__(*layers)


def _backbone(cfg: PolicyConfig) -> nn.Module:
    if cfg.encoder == SMALL_CNN:
        net = SmallCnn()
        if cfg.encoder_weights is not None:
            weights = Path(cfg.encoder_weights).expanduser()
            if not weights.is_file():
                raise PolicyConfigError(f"the encoder's weights {weights} (for {SMALL_CNN}) are not on disk")
            net.load_state_dict(torch.load(weights, map_location="cpu", weights_only=True))
        return net
    return _timm_backbone(cfg)


def _timm_backbone(cfg: PolicyConfig) -> nn.Module:
    weights = None
    if cfg.encoder_weights is not None:
        weights = Path(cfg.encoder_weights).expanduser()
        if not weights.is_file():
            raise PolicyConfigError(
                f"the encoder's pretrained weights {weights} (for {cfg.encoder}) are not on disk: download them once "
                f"(e.g. `huggingface-cli download timm/{cfg.encoder.split('.')[0]}`) and give that file as "
                "encoder_weights; nothing is downloaded at run time")
    try:
        import timm
    except Exception as exc:  # an ImportError, or a broken torchvision underneath (a RuntimeError)
        raise PolicyConfigError(f"the camera encoder {cfg.encoder!r} needs timm (the desktop extra: pip install -e "
                                f"'.[desktop]'), and importing it failed: {exc}; encoder {SMALL_CNN!r} needs "
                                "no timm") from exc
    kwargs = {"num_classes": 0, "global_pool": ""}  # the token / feature map: the policy picks its feature
    if weights is not None:
        return timm.create_model(cfg.encoder, pretrained=True, pretrained_cfg_overlay={"file": str(weights)},
                                 **kwargs)
    return timm.create_model(cfg.encoder, pretrained=False, **kwargs)


class ObsEncoder(nn.Module):
    def __init__(self, cfg: PolicyConfig):
        super().__init__()
        self.rgb_keys = sorted(cfg.rgb_keys)
        self.low_dim_keys = sorted(cfg.low_dim_obs)
        self.low_dims = dict(cfg.low_dim_obs)
        self.n_obs_steps = cfg.n_obs_steps
        self.augment = Augmentation(cfg.crop_ratio, cfg.color_jitter)
        self.key_model_map = nn.ModuleDict({k: _backbone(cfg) for k in self.rgb_keys})
        self.register_buffer("image_mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("image_std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        self.image_feature_dim = 0
        if self.rgb_keys:
            with torch.no_grad():
                probe = torch.zeros(1, 3, cfg.image_size_px, cfg.image_size_px)
                self.image_feature_dim = self._feature(self.key_model_map[self.rgb_keys[0]](probe)).shape[-1]

    @staticmethod
    def _feature(raw: torch.Tensor) -> torch.Tensor:
        if raw.dim() == 3:  # (N, tokens, F): a transformer; the CLS token
            return raw[:, 0]
        if raw.dim() == 4:  # (N, C, H, W): a CNN; the spatial mean
            return raw.mean(dim=(-2, -1))
        return raw

    @property
    def output_dim(self) -> int:
        low = sum(d * steps for d, steps in self.low_dims.values())
        return len(self.rgb_keys) * self.n_obs_steps * self.image_feature_dim + low

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        features = []
        for key in self.rgb_keys:
            img = self.augment(obs[key], self.training)  # (B, T, 3, H, W) in [0, 1]
            b, t = img.shape[:2]
            x = (img.reshape(b * t, *img.shape[2:]) - self.image_mean) / self.image_std
            features.append(self._feature(self.key_model_map[key](x)).reshape(b, -1))
        for key in self.low_dim_keys:
            features.append(obs[key].reshape(obs[key].shape[0], -1))
        return torch.cat(features, dim=-1)


class DiffusionPolicy(nn.Module):
    def __init__(self, cfg: PolicyConfig):
        super().__init__()
        from diffusers import DDIMScheduler

        if cfg.horizon % 2 ** (len(cfg.down_dims) - 1):
            raise PolicyConfigError(f"horizon {cfg.horizon} is not a multiple of {2 ** (len(cfg.down_dims) - 1)}, "
                                    f"which the U-Net's {len(cfg.down_dims)} levels need: choose e.g. 16, 32 or 64")
        self.cfg = cfg
        self.obs_encoder = ObsEncoder(cfg)
        self.model = ConditionalUnet1D(cfg.action_dim, self.obs_encoder.output_dim, cfg.diffusion_step_embed_dim,
                                       cfg.down_dims, cfg.kernel_size, cfg.n_groups, cfg.cond_predict_scale)
        self.normalizer = Normalizer()
        # Epsilon prediction only: the loss and UMI's checkpoints are written for it.
        self.noise_scheduler = DDIMScheduler(
            num_train_timesteps=cfg.num_train_timesteps, beta_schedule=cfg.beta_schedule, beta_start=cfg.beta_start,
            beta_end=cfg.beta_end, clip_sample=cfg.clip_sample, set_alpha_to_one=cfg.set_alpha_to_one,
            steps_offset=cfg.steps_offset, prediction_type="epsilon")

    def _condition(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.obs_encoder(self.normalizer.normalize_dict(obs))

    def compute_loss(self, obs: dict[str, torch.Tensor], action: torch.Tensor,
                     generator: torch.Generator | None = None) -> torch.Tensor:
        """The denoising loss (epsilon prediction, MSE) of a batch: obs as predict_action takes it, action
        (B, horizon, action_dim) unnormalised."""
        cond = self._condition(obs)
        x0 = self.normalizer.normalize("action", action)
        noise = torch.randn(x0.shape, generator=generator, device=x0.device, dtype=x0.dtype)
        t = torch.randint(0, self.cfg.num_train_timesteps, (x0.shape[0],), generator=generator,
                          device=x0.device)
        noisy = self.noise_scheduler.add_noise(x0, noise, t)
        return F.mse_loss(self.model(noisy, t, cond), noise)

    def timesteps(self, device: torch.device) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """The DDIM steps as (host, device) timestep pairs: the scheduler indexes its host tables with the
        first, the U-Net takes the second (made beforehand, so that no copy happens inside a CUDA graph)."""
        self.noise_scheduler.set_timesteps(self.cfg.num_inference_steps)
        return [(t, t.to(device)) for t in self.noise_scheduler.timesteps]

    def denoise(self, obs: dict[str, torch.Tensor], noise: torch.Tensor,
                steps: list[tuple[torch.Tensor, torch.Tensor]] | None = None, bf16: bool = False) -> torch.Tensor:
        """The sampling loop from ``noise`` (B, horizon, action_dim): the condition, every U-Net call and DDIM
        step, the unnormalisation (eager here; umi_policy.fast records it as a CUDA graph). ``bf16``: encoder and
        U-Net under bf16 autocast, the scheduler's arithmetic in fp32."""
        steps = steps if steps is not None else self.timesteps(noise.device)
        autocast = (torch.autocast(noise.device.type, dtype=torch.bfloat16) if bf16
                    else contextlib.nullcontext())
        with autocast:
            cond = self._condition(obs)
        x = noise
        for t_host, t_dev in steps:
            with autocast:
                eps = self.model(x, t_dev, cond)
            x = self.noise_scheduler.step(eps.float(), t_host, x).prev_sample
        return self.normalizer.unnormalize("action", x)

    @torch.no_grad()
    def predict_action(self, obs: dict[str, torch.Tensor], generator: torch.Generator | None = None) -> torch.Tensor:
        """(B, horizon, action_dim) actions, unnormalised (relative poses and widths, umi_policy.pose_repr)."""
        first = next(iter(obs.values()))
        noise = torch.randn((first.shape[0], self.cfg.horizon, self.cfg.action_dim), generator=generator,
                            device=first.device)
        return self.denoise(obs, noise)


def ema_parameters(policy: DiffusionPolicy) -> list[nn.Parameter]:
    """The weights an EMA follows: the networks' (the normaliser's constants are fitted, not trained), in module
    order, which is the same for every policy of one configuration."""
    return [p for name, p in policy.named_parameters() if not name.startswith("normalizer.")]


def make_ema(policy: DiffusionPolicy):
    """UMI's EMA of the weights (power 0.75, at most 0.9999, from the first step): diffusers' EMAModel, over
    ema_parameters(policy); step it and copy it with the same list."""
    from diffusers.training_utils import EMAModel

    return EMAModel(ema_parameters(policy), decay=0.9999, min_decay=0.0, update_after_step=0, use_ema_warmup=True,
                    inv_gamma=1.0, power=0.75)
