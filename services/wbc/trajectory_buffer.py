"""The WBC runtime's buffer of absolute-time TCP targets (task frame), fed by ``ee/trajectory`` chunks.

A policy sends a chunk every 0.1-1 s whose waypoints overlap the previous chunk's future. The buffer keeps
samples (time, position, orientation, gripper width); a new chunk replaces everything from ``now`` on, and for
``smoothing_s`` after ``now`` the target moves from the old path to the new one (a smoothstep blend sampled every
``blend_step_s``), so a chunk that disagrees with the last one does not step the target. Sampling interpolates
linearly in position and width and by slerp in orientation, the same rules as the training trajectories
(umi_traj.packed), and holds the first / last pose outside the buffer's span.

Times are seconds on one clock (the service uses the UNIX epoch, the clock of EEWaypoint.time_ns); nothing here
reads a clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from umi_traj.rotations import SMALL_ANGLE_RAD, quat_slerp, quat_to_matrix_entries

HISTORY_S = 1.0  # past samples kept: preview times reach back 60 ms, and a replace blends from the old path


class TrajectoryRejected(ValueError):
    """A chunk that cannot be used; the message says what was wrong with it."""


@dataclass(frozen=True)
class Samples:
    time_s: np.ndarray  # (N,) strictly increasing
    pos_m: np.ndarray  # (N, 3)
    quat_wxyz: np.ndarray  # (N, 4) unit
    gripper_width_m: np.ndarray  # (N,)


def validate(time_s, pos_m, quat_wxyz, gripper_width_m) -> Samples:
    """Arrays of a received chunk as Samples, or TrajectoryRejected naming the first problem."""
    t = np.asarray(time_s, dtype=np.float64)
    p = np.asarray(pos_m, dtype=np.float64).reshape(-1, 3)
    q = np.asarray(quat_wxyz, dtype=np.float64).reshape(-1, 4)
    w = np.asarray(gripper_width_m, dtype=np.float64)
    n = t.shape[0]
    if n == 0:
        raise TrajectoryRejected("the trajectory has no waypoints")
    if not (p.shape[0] == q.shape[0] == w.shape[0] == n):
        raise TrajectoryRejected(f"waypoint arrays disagree in length ({n} times, {p.shape[0]} positions, "
                                 f"{q.shape[0]} orientations, {w.shape[0]} widths)")
    for name, a in (("time", t), ("position", p), ("orientation", q), ("gripper width", w)):
        if not np.isfinite(a).all():
            raise TrajectoryRejected(f"a waypoint {name} is not finite")
    if n > 1 and not (np.diff(t) > 0).all():
        raise TrajectoryRejected("waypoint times are not strictly increasing")
    norm = np.linalg.norm(q, axis=-1)
    if not (np.abs(norm - 1.0) < 1e-3).all():
        raise TrajectoryRejected(f"a waypoint orientation is not a unit quaternion (norm {norm.min():.4f} to "
                                 f"{norm.max():.4f})")
    return Samples(t, p, q / norm[:, None], w)


def _sample(s: Samples, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.clip(np.asarray(t, dtype=np.float64), s.time_s[0], s.time_s[-1])
    if s.time_s.shape[0] == 1:
        shape = t.shape
        return (np.broadcast_to(s.pos_m[0], (*shape, 3)).copy(), np.broadcast_to(s.quat_wxyz[0], (*shape, 4)).copy(),
                np.full(shape, s.gripper_width_m[0]))
    i1 = np.clip(np.searchsorted(s.time_s, t, side="right"), 1, s.time_s.shape[0] - 1)
    i0 = i1 - 1
    a = (t - s.time_s[i0]) / (s.time_s[i1] - s.time_s[i0])
    pos = s.pos_m[i0] + a[..., None] * (s.pos_m[i1] - s.pos_m[i0])
    quat = quat_slerp(s.quat_wxyz[i0], s.quat_wxyz[i1], a)
    width = s.gripper_width_m[i0] + a * (s.gripper_width_m[i1] - s.gripper_width_m[i0])
    return pos, quat, width


def _slerp_matrix(q0: list[float], q1: list[float], a: float) -> tuple[float, ...]:
    """The rotation matrix (row-major, 9 values) of quat_slerp(q0, q1, a), in scalar arithmetic."""
    w0, x0, y0, z0 = q0
    w1, x1, y1, z1 = q1
    d = w0 * w1 + x0 * x1 + y0 * y1 + z0 * z1
    if d < 0.0:  # the short way round
        w1, x1, y1, z1, d = -w1, -x1, -y1, -z1, -d
    theta = math.acos(min(d, 1.0))
    sin_theta = math.sin(theta)
    if sin_theta < SMALL_ANGLE_RAD:
        k0, k1 = 1.0 - a, a
    else:
        k0, k1 = math.sin((1.0 - a) * theta) / sin_theta, math.sin(a * theta) / sin_theta
    return quat_to_matrix_entries(k0 * w0 + k1 * w1, k0 * x0 + k1 * x1, k0 * y0 + k1 * y1, k0 * z0 + k1 * z1)


class TrajectoryBuffer:
    def __init__(self, smoothing_s: float = 0.1, blend_step_s: float = 0.01):
        if smoothing_s < 0 or blend_step_s <= 0:
            raise ValueError("smoothing_s must be >= 0 and blend_step_s > 0")
        self.smoothing_s = smoothing_s
        self.blend_step_s = blend_step_s
        self._s: Samples | None = None

    @property
    def empty(self) -> bool:
        return self._s is None

    @property
    def end_s(self) -> float:
        """Time of the last target (inf when empty: an empty buffer is not "past its end", it holds nothing)."""
        return float("inf") if self._s is None else float(self._s.time_s[-1])

    def hold(self, now_s: float, pos_m, quat_wxyz, gripper_width_m: float) -> None:
        """Replace everything with one pose held from now on (stand still at the current TCP)."""
        self._s = validate([now_s], [pos_m], [quat_wxyz], [gripper_width_m])

    def replace(self, chunk: Samples, now_s: float) -> None:
        """The chunk replaces the future from now_s on, blended in over smoothing_s (the blend starts from the
        old target path, or from the chunk itself when the buffer is empty)."""
        old = self._s
        if old is None:
            self._s = chunk
            return
        if self.smoothing_s == 0:
            self._s = self._join(old, now_s, chunk, chunk.time_s >= now_s)
            return
        t_blend = now_s + np.arange(0.0, self.smoothing_s, self.blend_step_s)
        p_old, q_old, w_old = _sample(old, t_blend)
        p_new, q_new, w_new = _sample(chunk, t_blend)
        x = (t_blend - now_s) / self.smoothing_s
        a = x * x * (3.0 - 2.0 * x)  # smoothstep: no velocity step at either end of the blend
        blend = Samples(t_blend, p_old + a[:, None] * (p_new - p_old), quat_slerp(q_old, q_new, a),
                        w_old + a * (w_new - w_old))
        end = now_s + self.smoothing_s
        tail = chunk.time_s >= end
        merged = Samples(np.concatenate((blend.time_s, chunk.time_s[tail])),
                         np.concatenate((blend.pos_m, chunk.pos_m[tail])),
                         np.concatenate((blend.quat_wxyz, chunk.quat_wxyz[tail])),
                         np.concatenate((blend.gripper_width_m, chunk.gripper_width_m[tail])))
        if not tail.any():  # the chunk ends inside the blend window: finish on its last pose
            last = _sample(chunk, np.array([end]))
            merged = Samples(np.append(merged.time_s, end), np.concatenate((merged.pos_m, last[0])),
                             np.concatenate((merged.quat_wxyz, last[1])), np.append(merged.gripper_width_m, last[2]))
        self._s = self._join(old, now_s, merged, np.ones(merged.time_s.shape[0], dtype=bool))

    @staticmethod
    def _join(old: Samples, now_s: float, new: Samples, sel: np.ndarray) -> Samples:
        """Old samples in [now - HISTORY_S, now) followed by new's samples where sel (all at or after now)."""
        past = (old.time_s < now_s) & (old.time_s >= now_s - HISTORY_S)
        if not sel.any() and not past.any():
            return new
        return Samples(np.concatenate((old.time_s[past], new.time_s[sel])),
                       np.concatenate((old.pos_m[past], new.pos_m[sel])),
                       np.concatenate((old.quat_wxyz[past], new.quat_wxyz[sel])),
                       np.concatenate((old.gripper_width_m[past], new.gripper_width_m[sel])))

    def sample_rotations(self, time_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What sample() gives, with rotation matrices (K, 3, 3) for the quaternions: the control step's form.
        The slerp and the matrix of each target are scalar arithmetic (_slerp_matrix): for the handful of preview
        targets this and the interpolation take ~50 us on a core of this VM, where sample() and quat_to_matrix()
        took ~160 us (each numpy call on small arrays costs microseconds; docs/wbc_service.md)."""
        s = self._s
        if s is None:
            raise RuntimeError("the trajectory buffer is empty: hold() a pose first")
        n = s.time_s.shape[0]
        t = np.minimum(np.maximum(np.asarray(time_s, dtype=np.float64), s.time_s[0]), s.time_s[-1])
        if n == 1:
            i0 = i1 = np.zeros(t.shape, dtype=np.intp)
            a = np.zeros_like(t)
        else:
            i1 = np.minimum(np.maximum(np.searchsorted(s.time_s, t, side="right"), 1), n - 1)  # as _sample
            i0 = i1 - 1
            a = (t - s.time_s[i0]) / (s.time_s[i1] - s.time_s[i0])
        pos = s.pos_m[i0] + a[:, None] * (s.pos_m[i1] - s.pos_m[i0])
        width = s.gripper_width_m[i0] + a * (s.gripper_width_m[i1] - s.gripper_width_m[i0])
        rot = np.array([_slerp_matrix(q0, q1, aj) for q0, q1, aj in
                        zip(s.quat_wxyz[i0].tolist(), s.quat_wxyz[i1].tolist(), a.tolist(), strict=True)])
        return pos, rot.reshape(-1, 3, 3), width

    def sample(self, time_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(pos (..., 3), quat wxyz (..., 4), gripper width (...)) at the given times."""
        if self._s is None:
            raise RuntimeError("the trajectory buffer is empty: hold() a pose first")
        return _sample(self._s, np.asarray(time_s, dtype=np.float64))
