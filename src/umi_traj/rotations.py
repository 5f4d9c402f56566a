"""Batched unit-quaternion maths (numpy, scalar first: w, x, y, z, MuJoCo's convention).

Every function takes arrays of shape (..., 4) / (..., 3) and broadcasts over the leading axes, because the
trajectory code works on whole sets at once. Rotations act on column vectors: ``quat_mul(a, b)`` is "first b,
then a", as ``R_a @ R_b``.
"""

from __future__ import annotations

import math

import numpy as np

# Below this rotation angle slerp falls back to normalised lerp (sin(theta) ~ theta: no cancellation).
SMALL_ANGLE_RAD = 1e-9


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack(
        (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ),
        axis=-1,
    )


def quat_conj(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_normalize(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_from_axis_angle(axis: np.ndarray, angle_rad: np.ndarray | float) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * np.asarray(angle_rad, dtype=np.float64)[..., None]
    return np.concatenate((np.cos(half), np.sin(half) * axis), axis=-1)


def quat_from_rotvec(rotvec_rad: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle, rad; UMI's ``eef_rot_axis_angle``) to a unit quaternion."""
    rv = np.asarray(rotvec_rad, dtype=np.float64)
    angle = np.linalg.norm(rv, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(half)/angle -> 1/2 as angle -> 0 (Taylor to 4th order is exact in float64 below 1e-4 rad).
    small = angle < 1e-4
    scale = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / np.where(small, 1.0, angle))
    return np.concatenate((np.cos(half), scale * rv), axis=-1)


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Unit quaternion to a rotation vector with angle in [0, pi] (the official pickles' ``ee_axis_angle``)."""
    q = np.asarray(q, dtype=np.float64)
    q = np.where(q[..., :1] < 0.0, -q, q)  # w >= 0: the short way round, angle <= pi
    vec_norm = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(vec_norm, q[..., :1])
    small = vec_norm < 1e-12
    scale = np.where(small, 2.0, angle / np.where(small, 1.0, vec_norm))
    return scale * q[..., 1:]


def quat_to_matrix_entries(w: float, x: float, y: float, z: float) -> tuple[float, ...]:
    """One quaternion's rotation matrix (row-major, 9 floats; the quaternion need not be unit), in scalar
    arithmetic: for single poses on the control path, where numpy's per-call cost dominates."""
    s = 2.0 / (w * w + x * x + y * y + z * z)
    return (1.0 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y),
            s * (x * y + w * z), 1.0 - s * (x * x + z * z), s * (y * z - w * x),
            s * (x * z - w * y), s * (y * z + w * x), 1.0 - s * (x * x + y * y))


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.moveaxis(quat_normalize(q), -1, 0)
    return np.stack(
        (
            np.stack((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)), axis=-1),
            np.stack((2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)), axis=-1),
            np.stack((2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)), axis=-1),
        ),
        axis=-2,
    )


def quat_from_matrix(rot: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) to unit quaternions with w >= 0 (the largest of the four candidates as the
    pivot, so no division by a small number)."""
    r = np.asarray(rot, dtype=np.float64)
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    # 4 q_i^2 for i = w, x, y, z from the diagonal; the off-diagonal sums and differences give the rest.
    sq = np.stack((1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22), axis=-1)
    d21, d02, d10 = r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]
    s10, s02, s21 = r[..., 1, 0] + r[..., 0, 1], r[..., 0, 2] + r[..., 2, 0], r[..., 2, 1] + r[..., 1, 2]
    candidates = np.stack((
        np.stack((sq[..., 0], d21, d02, d10), axis=-1),
        np.stack((d21, sq[..., 1], s10, s02), axis=-1),
        np.stack((d02, s10, sq[..., 2], s21), axis=-1),
        np.stack((d10, s02, s21, sq[..., 3]), axis=-1),
    ), axis=-2)  # row i = 4 q_i q (up to the sign of q_i)
    best = np.argmax(sq, axis=-1)[..., None, None]
    q = np.take_along_axis(candidates, np.broadcast_to(best, (*best.shape[:-2], 1, 4)), axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0.0, -q, q)


def rot6d_from_matrix(rot: np.ndarray) -> np.ndarray:
    """6D rotation = the first two ROWS of the rotation matrix, flattened (UMI's and our WBC's convention;
    umi_wbc.obs.rot6d is the torch form of the same)."""
    r = np.asarray(rot, dtype=np.float64)
    return r[..., :2, :].reshape(*r.shape[:-2], 6)


def matrix_from_rot6d(d6: np.ndarray) -> np.ndarray:
    """Back from 6D (any two non-parallel rows): Gram-Schmidt on the two rows, the third their cross product."""
    d6 = np.asarray(d6, dtype=np.float64)
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = a1 / np.linalg.norm(a1, axis=-1, keepdims=True)
    a2 = a2 - (b1 * a2).sum(-1, keepdims=True) * b1
    b2 = a2 / np.linalg.norm(a2, axis=-1, keepdims=True)
    return np.stack((b1, b2, np.cross(b1, b2)), axis=-2)


def se3_np(rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations and (..., 3) positions -> (..., 4, 4) transforms."""
    rot, pos = np.asarray(rot, dtype=np.float64), np.asarray(pos, dtype=np.float64)
    t = np.zeros((*np.broadcast_shapes(rot.shape[:-2], pos.shape[:-1]), 4, 4))
    t[..., :3, :3] = rot
    t[..., :3, 3] = pos
    t[..., 3, 3] = 1.0
    return t


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (..., 3) by q (..., 4)."""
    return np.einsum("...ij,...j->...i", quat_to_matrix(q), np.asarray(v, dtype=np.float64))


def quat_from_euler_sxyz(roll_rad, pitch_rad, yaw_rad) -> np.ndarray:
    """Static-axes x, y, z Euler angles (transforms3d's "sxyz"): R = Rz(yaw) Ry(pitch) Rx(roll).

    The official random-trajectory generator draws its orientations in this convention."""
    qx = quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), roll_rad)
    qy = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), pitch_rad)
    qz = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), yaw_rad)
    return quat_mul(qz, quat_mul(qy, qx))


def quat_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Geodesic angle between two orientations, rad in [0, pi] (sign of either quaternion irrelevant)."""
    # atan2 of the relative rotation, not arccos(|a.b|): arccos is ill-conditioned near 1 (float32 quaternions
    # 5 ms apart would read as ~0.1 rad/s of noise).
    rel = quat_mul(quat_conj(a), b)
    return 2.0 * np.arctan2(np.linalg.norm(rel[..., 1:], axis=-1), np.abs(rel[..., 0]))


def quat_slerp(q0: np.ndarray, q1: np.ndarray, alpha: np.ndarray | float) -> np.ndarray:
    """Spherical linear interpolation, shortest path, broadcasting; alpha 0 and 1 return q0 and q1 exactly (q1
    negated where that is the short way round)."""
    q0 = np.asarray(q0, dtype=np.float64)
    q1 = np.asarray(q1, dtype=np.float64)
    a = np.asarray(alpha, dtype=np.float64)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0.0, -q1, q1)  # the short way round
    cos_theta = np.clip(np.abs(dot), -1.0, 1.0)
    theta = np.arccos(cos_theta)
    sin_theta = np.sin(theta)
    small = sin_theta < SMALL_ANGLE_RAD
    safe_sin = np.where(small, 1.0, sin_theta)
    w0 = np.where(small, 1.0 - a, np.sin((1.0 - a) * theta) / safe_sin)
    w1 = np.where(small, a, np.sin(a * theta) / safe_sin)
    q = w0 * q0 + w1 * q1
    q = np.where(small, q / np.linalg.norm(q, axis=-1, keepdims=True), q)
    # Exact end points: a set sampled at its own knots returns its stored values bit for bit.
    q = np.where(a == 0.0, q0, q)
    return np.where(a == 1.0, q1, q)


def make_sign_continuous(q: np.ndarray, starts: np.ndarray | None = None) -> np.ndarray:
    """Flip quaternions so consecutive ones have a non-negative dot product (q and -q are the same rotation;
    interpolation and finite differences need the consistent sign). ``starts`` (K+1 offsets) keeps the
    trajectories of a set independent: each keeps the sign of its first sample."""
    q = np.array(q, dtype=np.float64, copy=True)
    if len(q) < 2:
        return q
    flip = np.sum(q[1:] * q[:-1], axis=-1) < 0.0
    if starts is not None:
        first = np.asarray(starts[1:-1], dtype=np.int64)
        flip[first[first > 0] - 1] = False  # no flip carried across a trajectory boundary
    parity = np.concatenate(([False], np.logical_xor.accumulate(flip)))
    if starts is not None:
        # Restart the parity at each trajectory: XOR with the parity at its first row.
        starts = np.asarray(starts, dtype=np.int64)
        lengths = np.diff(starts)
        parity ^= np.repeat(parity[starts[:-1]], lengths)
    q[parity] *= -1.0
    return q


def angular_speed_radps(q: np.ndarray, time_s: np.ndarray) -> np.ndarray:
    """Angular speed per sample of one trajectory by central differences (one-sided at the ends), rad/s."""
    q = np.asarray(q, dtype=np.float64)
    t = np.asarray(time_s, dtype=np.float64)
    n = len(t)
    if n < 2:
        return np.zeros(n)
    lo = np.concatenate(([0], np.arange(n - 2), [n - 2]))
    hi = np.concatenate(([1], np.arange(2, n), [n - 1]))
    return quat_angle(q[lo], q[hi]) / (t[hi] - t[lo])


def linear_speed_mps(pos_m: np.ndarray, time_s: np.ndarray) -> np.ndarray:
    """Speed per sample of one trajectory by central differences (one-sided at the ends), m/s."""
    p = np.asarray(pos_m, dtype=np.float64)
    t = np.asarray(time_s, dtype=np.float64)
    if len(t) < 2:
        return np.zeros(len(t))
    return np.linalg.norm(np.gradient(p, t, axis=0), axis=-1)


# The TCP (UMI convention: z out of the gripper, x right, y down as the GoPro image) pointing straight ahead (+x
# task), level: TCP x = -y, y = -z, z = +x. The official generators' base_ee_rotation, euler sxyz (-pi/2, 0, -pi/2),
# and robots/go2_arx5's tcp site at the home pose (10 deg up from this) agree.
Q_TCP_FORWARD = quat_from_euler_sxyz(-math.pi / 2, 0.0, -math.pi / 2)


def tcp_orientation(pitch_down_rad: float, yaw_rad: float = 0.0, roll_rad: float = 0.0) -> np.ndarray:
    """The TCP turned from Q_TCP_FORWARD: rolled about its own z (the gripper axis), pitched down about task y
    (pi/2 = pointing at the floor), then yawed about task z (positive = to the left)."""
    q_pitch = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), pitch_down_rad)
    q_yaw = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), yaw_rad)
    q_roll = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), roll_rad)
    return quat_mul(q_yaw, quat_mul(q_pitch, quat_mul(Q_TCP_FORWARD, q_roll)))
