"""Batched rigid-body maths in torch (quaternions w, x, y, z as MuJoCo; 4x4 homogeneous transforms)."""

from __future__ import annotations

import torch


def _quat_to_mat_basis() -> torch.Tensor:
    """C (16, 9) with R.flatten() = (q q^T).flatten() @ C for a unit quaternion q = (w, x, y, z)."""
    w, x, y, z = range(4)
    rows = (  # each entry of R as +-coefficients of the products q_a q_b (homogeneous form: no 1 - ...)
        {(w, w): 1, (x, x): 1, (y, y): -1, (z, z): -1}, {(x, y): 2, (w, z): -2}, {(x, z): 2, (w, y): 2},
        {(x, y): 2, (w, z): 2}, {(w, w): 1, (x, x): -1, (y, y): 1, (z, z): -1}, {(y, z): 2, (w, x): -2},
        {(x, z): 2, (w, y): -2}, {(y, z): 2, (w, x): 2}, {(w, w): 1, (x, x): -1, (y, y): -1, (z, z): 1},
    )
    basis = torch.zeros(16, 9, dtype=torch.float64)
    for entry, coeffs in enumerate(rows):
        for (a, b), c in coeffs.items():
            basis[4 * a + b, entry] = c
    return basis


_BASIS64 = _quat_to_mat_basis()
_SE3_BOTTOM64 = torch.tensor([[0.0, 0.0, 0.0, 1.0]], dtype=torch.float64)
_ON_DEVICE: dict[tuple[int, torch.device, torch.dtype], torch.Tensor] = {}


def _on_device(constant64: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """A module constant on ``like``'s device and dtype, made once per device: no host-to-device copy per call
    (in a training step such a copy would also wait for the GPU)."""
    key = (id(constant64), like.device, like.dtype)
    out = _ON_DEVICE.get(key)
    if out is None:
        out = _ON_DEVICE[key] = constant64.to(device=like.device, dtype=like.dtype)
    return out


def quat_to_mat(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices of quaternions (..., 4) -> (..., 3, 3), normalised first.

    One outer product and one matrix product (a handful of kernels on a GPU, where the entry-by-entry formula
    launched about thirty); the basis is made once per device."""
    basis = _on_device(_BASIS64, q)
    outer = (q.unsqueeze(-1) * q.unsqueeze(-2)).reshape(*q.shape[:-1], 16)
    rot = (outer @ basis) / (q * q).sum(-1, keepdim=True)
    return rot.reshape(*q.shape[:-1], 3, 3)


def quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack((
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ), dim=-1)


def quat_from_yaw(yaw_rad: torch.Tensor) -> torch.Tensor:
    half = 0.5 * yaw_rad
    zero = torch.zeros_like(half)
    return torch.stack((torch.cos(half), zero, zero, torch.sin(half)), dim=-1)


def quat_from_euler_xyz(roll: torch.Tensor, pitch: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
    cr, sr = torch.cos(roll / 2), torch.sin(roll / 2)
    cp, sp = torch.cos(pitch / 2), torch.sin(pitch / 2)
    cy, sy = torch.cos(yaw / 2), torch.sin(yaw / 2)
    return torch.stack((
        cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy,
    ), dim=-1)


def rotation_angle(rot_a: torch.Tensor, rot_b: torch.Tensor) -> torch.Tensor:
    """Angle (rad) of the rotation between two rotation matrices."""
    trace = (rot_a.transpose(-1, -2) @ rot_b).diagonal(dim1=-2, dim2=-1).sum(-1)
    return torch.acos(torch.clamp((trace - 1) * 0.5, -1.0, 1.0))


def se3(rot: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) + (..., 3) -> (..., 4, 4). Two concatenations of device tensors: writing the 1.0 into a zeros
    tensor instead took more kernels; the bottom row is made once per device."""
    bottom = _on_device(_SE3_BOTTOM64, pos)
    top = torch.cat((rot, pos.unsqueeze(-1)), dim=-1)
    return torch.cat((top, bottom.expand(*top.shape[:-2], 1, 4)), dim=-2)
