"""The whole-body controller's observation: one builder for training (thousands of envs) and the runtime (batch 1).

The layout (facts/wbc-training.md, "Actor observation"; paper's released checkpoints):

    joint pos - default (18) | joint vel x 0.05 (18) | projected gravity (3) | base angular velocity x 0.25 (3) |
    target positions x 10 (3 N) | target 6D rotations x 1.5 (6 N) | last action (18)

with N = 8 preview times (-0.06 ... +0.06 s every 20 ms, and +1.0 s): 132 values. Each target is expressed relative
to the (pose-latency-delayed) current TCP pose, inv(T_tcp) @ T_target, which is what makes the controller track in
the task frame (it sees where the target is from where its gripper is, not from where its body is). The body-frame
ablation ("(-) task-space") expresses them relative to the base instead, position scale 1.

An ``ObsLayout`` travels with every exported controller (its JSON); the runtime refuses a controller whose layout
differs from the one it builds (``ObsLayout.check_compatible``).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from typing import Literal

import torch

from umi_wbc.geometry import quat_to_mat

PAPER_TARGET_TIMES_S = (-0.06, -0.04, -0.02, 0.0, 0.02, 0.04, 0.06, 1.0)
OBS_FORMAT = "umi-wbc-obs/1"


class LayoutMismatch(ValueError):
    """A controller was trained with another observation layout than this runtime builds."""


@dataclass(frozen=True)
class ObsLayout:
    joint_names: tuple[str, ...]
    default_joint_pos_rad: tuple[float, ...]
    target_times_s: tuple[float, ...] = PAPER_TARGET_TIMES_S
    # "task": targets relative to the current TCP (the paper's controller); "body": relative to the base (ablation).
    target_frame: Literal["task", "body"] = "task"
    joint_pos_scale: float = 1.0
    joint_vel_scale: float = 0.05
    ang_vel_scale: float = 0.25
    target_pos_scale: float = 10.0
    target_rot_scale: float = 1.5
    # Training noise added after scaling (uniform in +-value, per term); the runtime adds none.
    noise: dict[str, float] = field(default_factory=lambda: {
        "joint_pos": 0.01, "joint_vel": 0.075, "gravity": 0.05, "ang_vel": 0.05})
    format: str = OBS_FORMAT

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def n_targets(self) -> int:
        return len(self.target_times_s)

    def terms(self) -> list[tuple[str, int]]:
        """(name, size) of each term in order: the layout a checkpoint's metadata states."""
        n, k = self.n_joints, self.n_targets
        return [("joint_pos", n), ("joint_vel", n), ("gravity", 3), ("ang_vel", 3),
                ("target_pos", 3 * k), ("target_rot6d", 6 * k), ("last_action", n)]

    @property
    def dim(self) -> int:
        return sum(size for _, size in self.terms())

    def to_dict(self) -> dict:
        d = asdict(self)
        d["terms"] = self.terms()
        d["dim"] = self.dim
        return d

    @classmethod
    def from_dict(cls, d: dict) -> ObsLayout:
        if d.get("format") != OBS_FORMAT:
            raise LayoutMismatch(f"observation layout format {d.get('format')!r} is not {OBS_FORMAT!r}")
        fields = {k: v for k, v in d.items() if k not in ("terms", "dim")}
        for k in ("joint_names", "default_joint_pos_rad", "target_times_s"):
            fields[k] = tuple(fields[k])
        layout = cls(**fields)
        if d.get("terms") is not None and [list(t) for t in layout.terms()] != [list(t) for t in d["terms"]]:
            raise LayoutMismatch("the stated observation terms do not follow from the layout's parameters")
        return layout

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    def check_compatible(self, other: ObsLayout) -> None:
        """Raise LayoutMismatch naming the first difference (noise excepted: it is training-only)."""
        mine, theirs = self.to_dict(), other.to_dict()
        for key in mine:
            if key == "noise":
                continue
            if mine[key] != theirs.get(key):
                raise LayoutMismatch(
                    f"the controller's observation {key} is {theirs.get(key)!r}, this runtime builds {mine[key]!r}: "
                    "use a controller trained for this layout or configure the runtime to match it"
                )


def rot6d(rot: torch.Tensor) -> torch.Tensor:
    """6D rotation = the first two ROWS of the rotation matrix (facts), flattened: (..., 3, 3) -> (..., 6)."""
    return rot[..., :2, :].reshape(*rot.shape[:-2], 6)


def invert_se3(t: torch.Tensor) -> torch.Tensor:
    """The inverse of rigid transforms (..., 4, 4); it keeps their bottom row (0, 0, 0, 1), so no constant is
    written (fewer kernels in the training env, and nothing made from host data)."""
    rot_t = t[..., :3, :3].transpose(-1, -2)
    return torch.cat((torch.cat((rot_t, -(rot_t @ t[..., :3, 3:4])), dim=-1), t[..., 3:, :]), dim=-2)


def projected_gravity(base_quat_wxyz: torch.Tensor) -> torch.Tensor:
    """Gravity direction (0, 0, -1) of the world in the base frame, from the base orientation (w, x, y, z)."""
    return -quat_to_mat(base_quat_wxyz)[..., 2, :]  # R^T @ (0, 0, -1) = -(third row of R)


def build_actor_obs(
    layout: ObsLayout,
    joint_pos_rad: torch.Tensor,  # (B, n)
    joint_vel_radps: torch.Tensor,  # (B, n)
    base_quat_wxyz: torch.Tensor,  # (B, 4) base in the task frame
    base_ang_vel_body_radps: torch.Tensor,  # (B, 3)
    tcp_in_task: torch.Tensor,  # (B, 4, 4) current (pose-latency-delayed) TCP pose
    base_in_task: torch.Tensor,  # (B, 4, 4) current base pose (used by the body-frame ablation)
    targets_in_task: torch.Tensor,  # (B, N, 4, 4) TCP targets at layout.target_times_s from now
    last_action: torch.Tensor,  # (B, n)
    default_joint_pos_rad: torch.Tensor,  # (n,)
) -> torch.Tensor:
    b = joint_pos_rad.shape[0]
    reference = tcp_in_task if layout.target_frame == "task" else base_in_task
    # Targets in the reference frame, reference^-1 @ target, without building the inverse: R^T [R_k | p_k] in one
    # product, then R^T r off the positions. (Fewer, larger operations: the exported graph's node count is what a
    # batch-one step on the robot's CPU pays for.)
    ref_rot_t = reference[..., :3, :3].transpose(-1, -2)  # (B, 3, 3)
    rel = ref_rot_t.unsqueeze(1) @ targets_in_task[..., :3, :]  # (B, N, 3, 4)
    rel_pos = rel[..., 3] - (ref_rot_t @ reference[..., :3, 3:4]).transpose(-1, -2)  # (B, N, 3)
    pos_scale = layout.target_pos_scale if layout.target_frame == "task" else 1.0
    parts = {
        "joint_pos": (joint_pos_rad - default_joint_pos_rad) * layout.joint_pos_scale,
        "joint_vel": joint_vel_radps * layout.joint_vel_scale,
        "gravity": projected_gravity(base_quat_wxyz),
        "ang_vel": base_ang_vel_body_radps * layout.ang_vel_scale,
        "target_pos": rel_pos.reshape(b, -1) * pos_scale,
        "target_rot6d": rot6d(rel[..., :3]).reshape(b, -1) * layout.target_rot_scale,
        "last_action": last_action,
    }
    return torch.cat([parts[name] for name, _ in layout.terms()], dim=-1)


def add_noise(layout: ObsLayout, obs: torch.Tensor, generator: torch.Generator,
              amplitudes: torch.Tensor | None = None) -> torch.Tensor:
    """Training noise (uniform +-amplitude per term, after scaling) added to a built observation (a new tensor).

    ``amplitudes``: noise_amplitudes(layout) on obs's device, given by a caller that adds noise every step (one
    host-to-device copy less per step)."""
    if amplitudes is None:
        amplitudes = noise_amplitudes(layout, obs.device, obs.dtype)
    u = torch.rand(obs.shape, generator=generator, device=obs.device, dtype=obs.dtype)
    return obs + (u * 2 - 1) * amplitudes


def noise_amplitudes(layout: ObsLayout, device, dtype=torch.float32) -> torch.Tensor:
    """The noise amplitude of each observation value (layout.noise per term, 0 where it has none)."""
    per_value = [layout.noise.get(name, 0.0) for name, size in layout.terms() for _ in range(size)]
    return torch.tensor(per_value, device=device, dtype=dtype)
