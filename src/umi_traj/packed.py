"""A trajectory set as padded torch tensors, for batched lookup by (env index, time) in the training env.

Layout (K trajectories, T = the longest one's sample count on the uniform grid t = i / rate_hz):

| tensor | shape | dtype | meaning |
|---|---|---|---|
| ``pos_m`` | (K, T, 3) | float32 | TCP position, task frame |
| ``quat_wxyz`` | (K, T, 4) | float32 | TCP orientation, unit, sign-continuous along T |
| ``gripper_width_m`` | (K, T) | float32 | gripper opening |
| ``lengths`` | (K,) | int64 | valid samples of each trajectory; rows [lengths[k], T) repeat its last valid sample |
| ``duration_s`` | (K,) | float32 | (lengths - 1) / rate_hz |

plus ``rate_hz`` and ``dt_s`` = 1 / rate_hz (the grid step).

Padding repeats the final pose (as the official loader pads), so a lookup past a trajectory's end holds its last
pose. ``lookup`` clamps to [0, duration] per trajectory and interpolates between the two neighbouring grid
samples (linear / slerp); at the physics and policy rates (multiples of 1 / rate_hz) it returns grid samples.
torch is imported here only: the rest of umi_traj needs numpy alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import torch

    from umi_traj.trajset import TrajectorySet


@dataclass(frozen=True)
class PackedTrajectories:
    pos_m: torch.Tensor
    quat_wxyz: torch.Tensor
    gripper_width_m: torch.Tensor
    lengths: torch.Tensor
    duration_s: torch.Tensor
    rate_hz: float

    def __len__(self) -> int:
        return int(self.pos_m.shape[0])

    @property
    def dt_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def device(self) -> torch.device:
        return self.pos_m.device

    def lookup(self, traj_index: torch.Tensor, t_s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Poses of trajectories ``traj_index`` (E,) at times ``t_s`` (E,) or (E, P) (e.g. P preview times per env).

        Returns pos (E[, P], 3), quat (E[, P], 4), gripper width (E[, P])."""
        import torch

        idx = traj_index.to(device=self.device, dtype=torch.long)
        t = t_s.to(device=self.device, dtype=self.pos_m.dtype)
        if t.dim() == idx.dim() + 1:
            idx = idx.unsqueeze(-1).expand_as(t)
        last = (self.lengths[idx] - 1).to(t.dtype)
        x = torch.minimum((t * self.rate_hz).clamp_min(0.0), last)
        i0 = x.floor().long()
        i1 = torch.minimum(i0 + 1, self.lengths[idx] - 1)
        a = (x - i0.to(x.dtype)).unsqueeze(-1)
        pos = (1.0 - a) * self.pos_m[idx, i0] + a * self.pos_m[idx, i1]
        quat = _slerp(self.quat_wxyz[idx, i0], self.quat_wxyz[idx, i1], a)
        a1 = a.squeeze(-1)
        width = (1.0 - a1) * self.gripper_width_m[idx, i0] + a1 * self.gripper_width_m[idx, i1]
        return pos, quat, width

    def lookup_index(self, traj_index: torch.Tensor, grid_index: torch.Tensor
                     ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The grid samples ``grid_index`` (E,) or (E, P) (time = index / rate_hz, clamped to each trajectory's
        samples) of trajectories ``traj_index`` (E,): ``lookup`` at times on the grid, without interpolating
        (a few kernels where ``lookup`` launches dozens: the training env asks for grid times only)."""
        import torch

        idx = traj_index
        if grid_index.dim() == idx.dim() + 1:
            idx = idx.unsqueeze(-1).expand_as(grid_index)
        i = torch.minimum(grid_index.clamp_min(0), self.lengths[idx] - 1)
        return self.pos_m[idx, i], self.quat_wxyz[idx, i], self.gripper_width_m[idx, i]


def _slerp(q0: torch.Tensor, q1: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    import torch

    dot = (q0 * q1).sum(-1, keepdim=True)
    q1 = torch.where(dot < 0, -q1, q1)
    cos_theta = dot.abs().clamp(max=1.0)
    theta = torch.acos(cos_theta)
    sin_theta = torch.sin(theta)
    small = sin_theta < 1e-4  # float32: below this, normalised lerp is as exact as slerp
    safe = torch.where(small, torch.ones_like(sin_theta), sin_theta)
    w0 = torch.where(small, 1.0 - a, torch.sin((1.0 - a) * theta) / safe)
    w1 = torch.where(small, a, torch.sin(a * theta) / safe)
    q = w0 * q0 + w1 * q1
    return q / q.norm(dim=-1, keepdim=True)


def pack(ts: TrajectorySet, device: Any = "cpu", dtype: Any = None, rate_hz: float | None = None) -> PackedTrajectories:
    import torch

    dtype = dtype or torch.float32
    rate = float(rate_hz or ts.sample_rate_hz)
    # Samples on the uniform grid i / rate: the stored samples themselves when the set is at that rate.
    lengths = np.floor(ts.durations_s * rate + 1e-6).astype(np.int64) + 1
    t_max = int(lengths.max())
    step = np.arange(t_max)
    grid_i = np.minimum(step[None, :], (lengths - 1)[:, None])  # padding repeats the last sample
    k = np.broadcast_to(np.arange(len(ts))[:, None], grid_i.shape)
    s = ts.sample(k, grid_i / rate)
    quat = torch.as_tensor(s.quat_wxyz, dtype=dtype)
    return PackedTrajectories(
        pos_m=torch.as_tensor(s.pos_m, dtype=dtype).to(device),
        quat_wxyz=(quat / quat.norm(dim=-1, keepdim=True)).to(device),
        gripper_width_m=torch.as_tensor(s.gripper_width_m, dtype=dtype).to(device),
        lengths=torch.as_tensor(lengths, dtype=torch.long).to(device),
        duration_s=torch.as_tensor((lengths - 1) / rate, dtype=dtype).to(device),
        rate_hz=rate,
    )
