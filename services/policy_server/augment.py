"""UMI's image augmentation, in plain torch (torchvision is not on every machine we train on).

UMI's encoder config lists ``transforms: [{type: RandomCrop, ratio: 0.95}, ColorJitter(brightness 0.3,
contrast 0.4, saturation 0.5, hue 0.08)]``: a random crop of ``ratio`` of the side, resized back, then colour
jitter. UMI applies them at inference too (facts/umi-formats.md: a known bug); here they run in training only,
and inference takes the centre crop of the same size, so a policy sees images at the scale it was trained at
and the same observation gives the same action.

Per sample, not per batch as torchvision's transforms on a batch tensor do: every sample gets its own crop and
colours, shared by its frames (the history must stay consistent over time).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

# UMI's training defaults (its train_diffusion_unet_timm config): what `umi policy train` uses.
UMI_CROP_RATIO = 0.95
UMI_COLOR_JITTER = (0.3, 0.4, 0.5, 0.08)  # brightness, contrast, saturation, hue (torchvision's meaning)

# ITU-R BT.601 luma, torchvision's grayscale weights.
_LUMA = (0.299, 0.587, 0.114)
# RGB <-> YIQ: a hue shift is a rotation of the (I, Q) chroma plane (torchvision goes through HSV; the rotation is
# the usual linear stand-in and keeps the jitter one matrix product per sample).
_RGB_TO_YIQ = ((0.299, 0.587, 0.114), (0.596, -0.274, -0.322), (0.211, -0.523, 0.312))


@dataclass(frozen=True)
class Augmentation:
    crop_ratio: float | None = None  # None: no crop (a policy trained without one)
    color_jitter: tuple[float, float, float, float] | None = None

    def __post_init__(self):
        if self.crop_ratio is not None and not 0.0 < self.crop_ratio <= 1.0:
            raise ValueError(f"crop ratio {self.crop_ratio}: give a fraction of the image side in (0, 1]")
        if self.color_jitter is not None and (len(self.color_jitter) != 4 or min(self.color_jitter) < 0
                                              or self.color_jitter[3] > 0.5):
            raise ValueError(f"colour jitter {self.color_jitter}: give brightness, contrast, saturation >= 0 "
                             "and hue in [0, 0.5]")

    def __call__(self, images: torch.Tensor, training: bool) -> torch.Tensor:
        """images (B, T, 3, H, W) in [0, 1] -> the same shape: in training a random crop and colour jitter per
        sample, otherwise the centre crop."""
        if self.crop_ratio is not None and self.crop_ratio < 1.0:
            images = crop_resize(images, self.crop_ratio, random=training)
        if training and self.color_jitter is not None:
            images = color_jitter(images, *self.color_jitter)
        return images


def crop_size(side_px: int, ratio: float) -> int:
    return int(side_px * ratio)  # UMI's RandomCrop(size=int(H * ratio))


def crop_resize(images: torch.Tensor, ratio: float, random: bool) -> torch.Tensor:
    """A (crop x crop) window per sample (random integer offsets, or torchvision's centre), resized back to
    (H, W) bilinearly: one affine grid per sample, so the whole batch is one grid_sample."""
    b, t, c, h, w = images.shape
    ch, cw = crop_size(h, ratio), crop_size(w, ratio)
    if random:
        top = torch.randint(0, h - ch + 1, (b,), device=images.device).to(images.dtype)
        left = torch.randint(0, w - cw + 1, (b,), device=images.device).to(images.dtype)
    else:
        top = torch.full((b,), float(int(round((h - ch) / 2.0))), device=images.device, dtype=images.dtype)
        left = torch.full((b,), float(int(round((w - cw) / 2.0))), device=images.device, dtype=images.dtype)
    # Output x in [-1, 1] (align_corners=False) samples input x * crop/side + centre of the window.
    theta = torch.zeros(b, 2, 3, device=images.device, dtype=images.dtype)
    theta[:, 0, 0] = cw / w
    theta[:, 1, 1] = ch / h
    theta[:, 0, 2] = (2.0 * left + cw) / w - 1.0
    theta[:, 1, 2] = (2.0 * top + ch) / h - 1.0
    theta = theta.repeat_interleave(t, dim=0)  # the frames of a sample share its window
    flat = images.reshape(b * t, c, h, w)
    grid = F.affine_grid(theta, [b * t, c, h, w], align_corners=False)
    # Resizing a crop clamps at the crop's edge pixels (not at its neighbours in the full image): the sample
    # points stay within the window's first and last pixel centres.
    lo = torch.stack(((2.0 * left + 1.0) / w - 1.0, (2.0 * top + 1.0) / h - 1.0), dim=-1)
    hi = torch.stack(((2.0 * (left + cw) - 1.0) / w - 1.0, (2.0 * (top + ch) - 1.0) / h - 1.0), dim=-1)
    grid = torch.maximum(torch.minimum(grid, hi.repeat_interleave(t, dim=0).view(b * t, 1, 1, 2)),
                         lo.repeat_interleave(t, dim=0).view(b * t, 1, 1, 2))
    return F.grid_sample(flat, grid, mode="bilinear", padding_mode="border", align_corners=False).reshape(
        images.shape)


def _factor(b: int, spread: float, like: torch.Tensor) -> torch.Tensor:
    return (1.0 + (torch.rand(b, device=like.device, dtype=like.dtype) * 2.0 - 1.0) * spread).view(b, 1, 1, 1, 1)


def _gray(images: torch.Tensor) -> torch.Tensor:
    r, g, bl = images.unbind(dim=2)
    return (_LUMA[0] * r + _LUMA[1] * g + _LUMA[2] * bl).unsqueeze(2)


def color_jitter(images: torch.Tensor, brightness: float, contrast: float, saturation: float,
                 hue: float) -> torch.Tensor:
    """torchvision's ColorJitter factors (brightness, contrast, saturation in [1 - x, 1 + x], hue in [-h, h]
    of a turn), one draw per sample, applied in that order and clipped to [0, 1] after each."""
    b = images.shape[0]
    x = images
    if brightness:
        x = (x * _factor(b, brightness, x)).clamp(0.0, 1.0)
    if contrast:
        mean = _gray(x).mean(dim=(1, 2, 3, 4), keepdim=True)  # over the sample's frames, as one image would
        x = ((x - mean) * _factor(b, contrast, x) + mean).clamp(0.0, 1.0)
    if saturation:
        gray = _gray(x)
        x = ((x - gray) * _factor(b, saturation, x) + gray).clamp(0.0, 1.0)
    if hue:
        angle = (torch.rand(b, device=x.device, dtype=x.dtype) * 2.0 - 1.0) * hue * 2.0 * math.pi
        to_yiq = torch.tensor(_RGB_TO_YIQ, device=x.device, dtype=x.dtype)
        cos, sin = torch.cos(angle), torch.sin(angle)
        rot = torch.zeros(b, 3, 3, device=x.device, dtype=x.dtype)
        rot[:, 0, 0] = 1.0
        rot[:, 1, 1], rot[:, 1, 2], rot[:, 2, 1], rot[:, 2, 2] = cos, -sin, sin, cos
        m = torch.linalg.inv(to_yiq) @ rot @ to_yiq  # (B, 3, 3): RGB -> rotated RGB
        x = torch.einsum("bij,btjhw->btihw", m, x).clamp(0.0, 1.0)
    return x


def umi_transforms(aug: Augmentation) -> list[dict] | None:
    """The augmentation as UMI's config lists it (obs_encoder.transforms)."""
    out: list[dict] = []
    if aug.crop_ratio is not None:
        out.append({"type": "RandomCrop", "ratio": aug.crop_ratio})
    if aug.color_jitter is not None:
        bri, con, sat, hue = aug.color_jitter
        out.append({"_target_": "torchvision.transforms.ColorJitter", "brightness": bri, "contrast": con,
                    "saturation": sat, "hue": hue})
    return out or None


def from_umi_transforms(transforms: list | None) -> tuple[Augmentation, list[str]]:
    """UMI's obs_encoder.transforms -> (Augmentation, the entries not understood, which are left out: they are
    training-time augmentations, and inference only needs the crop)."""
    crop, jitter, unknown = None, None, []
    for i, entry in enumerate(transforms or []):
        if not isinstance(entry, dict):
            unknown.append(repr(entry))
            continue
        if entry.get("type") == "RandomCrop" and i == 0:
            crop = float(entry["ratio"])
        elif str(entry.get("_target_", "")).endswith("ColorJitter"):
            jitter = tuple(float(_scalar(entry.get(k, 0.0))) for k in ("brightness", "contrast", "saturation", "hue"))
        else:
            unknown.append(str(entry.get("type") or entry.get("_target_")))
    return Augmentation(crop, jitter), unknown


def _scalar(v) -> float:
    # torchvision accepts (min, max) pairs too; the spread of a symmetric pair is what our factors take.
    if isinstance(v, (list, tuple)):
        return (float(v[1]) - float(v[0])) / 2.0
    return float(v)
