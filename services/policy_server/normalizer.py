"""Per-key linear normalisation of policy inputs and outputs, laid out as UMI's ``LinearNormalizer``.

Each key holds ``scale`` and ``offset`` (normalised = x * scale + offset, per last-axis element) and the
statistics they came from (``input_stats.{min, max, mean, std}``), in nested ParameterDicts, so a UMI
checkpoint's ``normalizer.params_dict.<key>.*`` entries load into this module by name.

UMI's choices (facts/umi-formats.md): positions and gripper widths range-normalised to [-1, 1]; 6D rotations
identity (scale 1, offset 0; they are already within [-1, 1]); images identity ([0, 1] from uint8 / 255).
"""

from __future__ import annotations

import torch
from torch import nn

RANGE_EPS = 1e-4  # a dimension that varies less than this is centred, not stretched (as UMI's _fit)


def _param(x: torch.Tensor) -> nn.Parameter:
    return nn.Parameter(x.detach().clone().float(), requires_grad=False)


def _entry(scale: torch.Tensor, offset: torch.Tensor, data: torch.Tensor | None) -> nn.ParameterDict:
    if data is None:
        data = torch.zeros(2, scale.shape[-1])
    stats = {"min": data.amin(0), "max": data.amax(0), "mean": data.mean(0), "std": data.std(0)}
    return nn.ParameterDict({"scale": _param(scale), "offset": _param(offset),
                             "input_stats": nn.ParameterDict({k: _param(v) for k, v in stats.items()})})


class Normalizer(nn.Module):
    def __init__(self):
        super().__init__()
        self.params_dict = nn.ParameterDict()

    # --- fitting -------------------------------------------------------------------------------------------
    def fit_range(self, key: str, data: torch.Tensor, out_min: float = -1.0, out_max: float = 1.0,
                  identity_dims: slice | list[int] | None = None) -> None:
        """Map data's per-dimension [min, max] (over all leading axes) onto [out_min, out_max]; the dimensions in
        ``identity_dims`` stay as they are (an action's 6D rotation between its position and gripper width)."""
        flat = data.reshape(-1, data.shape[-1]).float()
        lo, hi = flat.amin(0), flat.amax(0)
        span = hi - lo
        flat_dims = span < RANGE_EPS
        span = torch.where(flat_dims, torch.full_like(span, out_max - out_min), span)
        scale = (out_max - out_min) / span
        offset = torch.where(flat_dims, (out_max + out_min) / 2 - lo, out_min - scale * lo)
        if identity_dims is not None:
            scale[identity_dims], offset[identity_dims] = 1.0, 0.0
        self.params_dict[key] = _entry(scale, offset, flat)

    def set_identity(self, key: str, dim: int, data: torch.Tensor | None = None) -> None:
        flat = None if data is None else data.reshape(-1, data.shape[-1]).float()
        self.params_dict[key] = _entry(torch.ones(dim), torch.zeros(dim), flat)

    # --- use -----------------------------------------------------------------------------------------------
    def keys(self) -> list[str]:
        return list(self.params_dict.keys())

    def _get(self, key: str) -> nn.ParameterDict:
        if key not in self.params_dict:
            raise KeyError(f"the normaliser has no entry {key!r} (it has: {', '.join(self.keys()) or 'none'})")
        return self.params_dict[key]

    def normalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        p = self._get(key)
        return x * p["scale"] + p["offset"]

    def unnormalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        p = self._get(key)
        return (x - p["offset"]) / p["scale"]

    def normalize_dict(self, d: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return {k: self.normalize(k, v) for k, v in d.items()}

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # Entries are made by fitting; loading (also as part of a policy) first makes each saved entry, with the
        # saved shapes, so that torch then fills it by name.
        head = prefix + "params_dict."
        for name in sorted({k[len(head):].split(".")[0] for k in state_dict if k.startswith(head)}):
            base = f"{head}{name}."
            try:
                stats = {k: torch.zeros_like(state_dict[f"{base}input_stats.{k}"]) for k in ("min", "max", "mean",
                                                                                            "std")}
                entry = {k: torch.zeros_like(state_dict[base + k]) for k in ("scale", "offset")}
            except KeyError:
                continue  # incomplete: torch reports the missing keys
            self.params_dict[name] = nn.ParameterDict({
                **{k: _param(v) for k, v in entry.items()},
                "input_stats": nn.ParameterDict({k: _param(v) for k, v in stats.items()})})
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
