"""The denoiser of the UMI diffusion policy: a 1-D temporal U-Net conditioned by FiLM on a global vector.

The architecture of diffusion_policy's ``ConditionalUnet1D`` as UMI configures it (facts/umi-formats.md: down dims
(256, 512, 1024), kernel 5, 8 groups, diffusion-step embedding 128, FiLM scale and bias), with the same module
tree, so the parameter names of a UMI checkpoint's ``model.*`` state dict are this module's names:

    diffusion_step_encoder.{1,3}.*               sinusoidal embedding -> Linear -> Mish -> Linear
    down_modules.<i>.{0,1}.*  down_modules.<i>.2.conv.*   two residual blocks, then a stride-2 conv (not the last)
    mid_modules.{0,1}.*
    up_modules.<i>.{0,1}.*    up_modules.<i>.2.conv.*     skip-concatenated residual blocks, a transposed conv
    final_conv.0.block.*, final_conv.1.*

A residual block: conv-GroupNorm-Mish, then FiLM from the condition (Mish -> Linear -> per-channel scale and bias),
conv-GroupNorm-Mish again, plus a 1x1 conv of the input when the channel count changes.

Shapes: sample (B, T, action_dim), timestep (B,) or a scalar, global_cond (B, cond_dim) -> (B, T, action_dim).
T must be divisible by 2 ** (len(down_dims) - 1).
"""

from __future__ import annotations

import math

import torch
from torch import nn


class SinusoidalPosEmb(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freq = torch.exp(torch.arange(half, device=x.device) * -(math.log(10000) / (half - 1)))
        emb = x.float()[:, None] * freq[None, :]
        return torch.cat((emb.sin(), emb.cos()), dim=-1)


class Conv1dBlock(nn.Module):
    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, n_groups: int = 8):
        super().__init__()
        self.block = nn.Sequential(
            nn.Conv1d(in_channels, out_channels, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, out_channels),
            nn.Mish(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.block(x)


class _ToChannels(nn.Module):
    """(B, C) -> (B, C, 1): a parameter-free step in the condition encoder (index 2, as in the original)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.unsqueeze(-1)


class ConditionalResidualBlock1D(nn.Module):
    def __init__(self, in_channels: int, out_channels: int, cond_dim: int, kernel_size: int = 3, n_groups: int = 8,
                 cond_predict_scale: bool = True):
        super().__init__()
        self.blocks = nn.ModuleList([
            Conv1dBlock(in_channels, out_channels, kernel_size, n_groups),
            Conv1dBlock(out_channels, out_channels, kernel_size, n_groups),
        ])
        self.out_channels = out_channels
        self.cond_predict_scale = cond_predict_scale
        cond_channels = 2 * out_channels if cond_predict_scale else out_channels
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, cond_channels), _ToChannels())
        self.residual_conv = nn.Conv1d(in_channels, out_channels, 1) if in_channels != out_channels else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        out = self.blocks[0](x)
        embed = self.cond_encoder(cond)
        if self.cond_predict_scale:  # FiLM: a scale and a bias per channel
            embed = embed.reshape(embed.shape[0], 2, self.out_channels, 1)
            out = embed[:, 0] * out + embed[:, 1]
        else:
            out = out + embed
        return self.blocks[1](out) + self.residual_conv(x)


class Downsample1d(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.conv = nn.Conv1d(dim, dim, 3, 2, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x)


class Upsample1d(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.conv = nn.ConvTranspose1d(dim, dim, 4, 2, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x)


class ConditionalUnet1D(nn.Module):
    def __init__(self, input_dim: int, global_cond_dim: int, diffusion_step_embed_dim: int = 128,
                 down_dims: tuple[int, ...] = (256, 512, 1024), kernel_size: int = 5, n_groups: int = 8,
                 cond_predict_scale: bool = True):
        super().__init__()
        dims = [input_dim, *down_dims]
        dsed = diffusion_step_embed_dim
        self.diffusion_step_encoder = nn.Sequential(
            SinusoidalPosEmb(dsed), nn.Linear(dsed, 4 * dsed), nn.Mish(), nn.Linear(4 * dsed, dsed))
        cond_dim = dsed + global_cond_dim

        def block(i: int, o: int) -> ConditionalResidualBlock1D:
            return ConditionalResidualBlock1D(i, o, cond_dim, kernel_size, n_groups, cond_predict_scale)

        in_out = list(zip(dims[:-1], dims[1:], strict=True))
        self.down_modules = nn.ModuleList(
            nn.ModuleList([block(i, o), block(o, o), Downsample1d(o) if k < len(in_out) - 1 else nn.Identity()])
            for k, (i, o) in enumerate(in_out))
        self.mid_modules = nn.ModuleList([block(dims[-1], dims[-1]), block(dims[-1], dims[-1])])
        # Every up level upsamples (the original's "is_last" test never holds here): back to the input length.
        self.up_modules = nn.ModuleList(
            nn.ModuleList([block(2 * o, i), block(i, i), Upsample1d(i)]) for i, o in reversed(in_out[1:]))
        self.final_conv = nn.Sequential(Conv1dBlock(down_dims[0], down_dims[0], kernel_size, n_groups),
                                        nn.Conv1d(down_dims[0], input_dim, 1))
        self.horizon_multiple = 2 ** (len(down_dims) - 1)

    def forward(self, sample: torch.Tensor, timestep: torch.Tensor | int, global_cond: torch.Tensor) -> torch.Tensor:
        if sample.shape[1] % self.horizon_multiple:
            raise ValueError(f"the horizon ({sample.shape[1]} steps) must be a multiple of {self.horizon_multiple} "
                             "for this U-Net's down dims")
        x = sample.transpose(1, 2)  # (B, C, T)
        t = torch.as_tensor(timestep, device=sample.device)
        t = t.expand(sample.shape[0]) if t.dim() == 0 else t
        cond = torch.cat((self.diffusion_step_encoder(t), global_cond), dim=-1)
        skips = []
        for res1, res2, down in self.down_modules:
            x = res2(res1(x, cond), cond)
            skips.append(x)
            x = down(x)
        for mid in self.mid_modules:
            x = mid(x, cond)
        for res1, res2, up in self.up_modules:
            x = up(res2(res1(torch.cat((x, skips.pop()), dim=1), cond), cond))
        return self.final_conv(x).transpose(1, 2)
