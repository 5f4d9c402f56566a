"""UMI's image augmentation (umi_policy.augment): random crop and colour jitter in training, the centre crop at
inference, per sample and shared by a sample's frames."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from umi_policy.augment import (
    UMI_COLOR_JITTER,
    UMI_CROP_RATIO,
    Augmentation,
    color_jitter,
    crop_resize,
    from_umi_transforms,
    umi_transforms,
)
from umi_policy.diffusion import SMALL_CNN, ObsEncoder, PolicyConfig


def images(b=3, t=2, h=20, w=20, seed=0) -> torch.Tensor:
    return torch.rand(b, t, 3, h, w, generator=torch.Generator().manual_seed(seed))


def window(x: torch.Tensor, top: int, left: int, size: int) -> torch.Tensor:
    """torchvision's crop then Resize (bilinear, align_corners=False) of (T, 3, H, W) frames."""
    crop = x[..., top:top + size, left:left + size]
    return F.interpolate(crop, size=x.shape[-2:], mode="bilinear", align_corners=False)


def test_the_centre_crop_is_torchvisions_crop_resized_back():
    x = images()
    out = crop_resize(x, 0.8, random=False)  # 20 px -> 16 px window at (2, 2)
    for b in range(x.shape[0]):
        assert torch.allclose(out[b], window(x[b], 2, 2, 16), atol=1e-5)


def test_random_crops_are_windows_of_the_image_per_sample_and_shared_by_its_frames():
    torch.manual_seed(3)
    x = images(b=8)
    x[:, 1] = x[:, 0]  # two equal frames per sample
    out = crop_resize(x, 0.8, random=True)
    assert torch.equal(out[:, 0], out[:, 1])  # one window per sample, its frames alike
    offsets = []
    for b in range(x.shape[0]):
        found = [(i, j) for i in range(5) for j in range(5)
                 if torch.allclose(out[b], window(x[b], i, j, 16), atol=1e-5)]
        assert len(found) == 1, b  # exactly one integer window gives the sample
        offsets.append(found[0])
    assert len(set(offsets)) > 1  # samples are cropped at different places


def test_colour_jitter_keeps_range_and_shares_factors_over_frames():
    torch.manual_seed(0)
    x = images(b=16) * 0.6 + 0.2
    out = color_jitter(x, *UMI_COLOR_JITTER)
    assert out.shape == x.shape and out.min() >= 0.0 and out.max() <= 1.0
    assert (out - x).abs().mean() > 0.01  # it changes the images
    # Brightness alone: one factor per sample, in [0.7, 1.3], the same for both frames.
    bright = color_jitter(x * 0.5, 0.3, 0.0, 0.0, 0.0) / (x * 0.5)
    per_sample = bright.flatten(1)
    assert torch.allclose(per_sample, per_sample[:, :1].expand_as(per_sample), atol=1e-5)
    assert per_sample.min() >= 0.7 - 1e-6 and per_sample.max() <= 1.3 + 1e-6
    # A hue shift turns colours about the grey axis: the luma stays (colours far from the gamut's edge).
    mid = images(b=4) * 0.2 + 0.4
    hue = color_jitter(mid, 0.0, 0.0, 0.0, 0.08)
    luma = torch.tensor([0.299, 0.587, 0.114]).view(1, 1, 3, 1, 1)
    assert torch.allclose((hue * luma).sum(2), (mid * luma).sum(2), atol=1e-4)
    assert (hue - mid).abs().max() > 1e-3


def test_the_encoder_augments_in_training_and_centre_crops_at_inference():
    cfg = PolicyConfig(rgb_keys=("camera0_rgb",), n_obs_steps=2, low_dim_obs={}, image_size_px=32,
                       encoder=SMALL_CNN, crop_ratio=UMI_CROP_RATIO, color_jitter=UMI_COLOR_JITTER)
    torch.manual_seed(0)
    enc = ObsEncoder(cfg)
    plain = ObsEncoder(PolicyConfig(**{**cfg.__dict__, "crop_ratio": None, "color_jitter": None}))
    plain.load_state_dict(enc.state_dict())
    obs = {"camera0_rgb": images(b=2, h=32, w=32)}
    enc.eval()
    plain.eval()
    with torch.no_grad():
        a, b = enc(obs), enc(obs)
        cropped = {"camera0_rgb": crop_resize(obs["camera0_rgb"], UMI_CROP_RATIO, random=False)}
        assert torch.equal(a, b)  # inference: deterministic
        assert torch.allclose(a, plain(cropped), atol=1e-6)  # ... and the centre crop (30 of 32 px)
        enc.train()
        assert not torch.allclose(enc(obs), enc(obs))  # training: a new crop and colours each call


def test_umis_transforms_config_round_trips_and_bad_values_are_refused():
    aug = Augmentation(UMI_CROP_RATIO, UMI_COLOR_JITTER)
    listed = umi_transforms(aug)
    assert listed[0] == {"type": "RandomCrop", "ratio": 0.95}
    assert listed[1]["_target_"] == "torchvision.transforms.ColorJitter" and listed[1]["hue"] == 0.08
    assert from_umi_transforms(listed) == (aug, [])
    assert from_umi_transforms(None) == (Augmentation(), [])
    assert umi_transforms(Augmentation()) is None
    # Pairs as torchvision also takes them, and an entry this policy does not know (left out, named).
    back, skipped = from_umi_transforms([{"type": "RandomCrop", "ratio": 0.9},
                                         {"_target_": "torchvision.transforms.ColorJitter",
                                          "brightness": [0.8, 1.2], "hue": [-0.1, 0.1]},
                                         {"_target_": "torchvision.transforms.RandomGrayscale", "p": 0.1}])
    assert back.crop_ratio == 0.9 and back.color_jitter == pytest.approx((0.2, 0.0, 0.0, 0.1))
    assert skipped == ["torchvision.transforms.RandomGrayscale"]
    with pytest.raises(ValueError, match="crop ratio 1.5"):
        Augmentation(1.5)
    with pytest.raises(ValueError, match="hue in"):
        Augmentation(None, (0.3, 0.4, 0.5, 0.8))
