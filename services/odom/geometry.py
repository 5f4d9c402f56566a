"""Rigid-body helpers shared by the odometry sources: quaternions (scalar first, as in umi.v1.Quaternion and MuJoCo),
rotation matrices, homogeneous transforms and the proto Pose conversions.

Array helpers take and return float64 numpy arrays; the ``*_f`` helpers work on plain Python floats because the
latency compensator calls them dozens of times per pose, where a 4-element numpy array costs more than it saves.
"""

from __future__ import annotations

import math

import numpy as np

from umi_core import msgs


def quat_to_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion (normalised first, so a slightly off-unit input is fine)."""
    w, x, y, z = np.asarray(q_wxyz, dtype=np.float64) / np.linalg.norm(q_wxyz)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat(rot: np.ndarray) -> np.ndarray:
    """Unit quaternion (w >= 0) of a rotation matrix; robust for every angle (Shepperd's method)."""
    m = np.asarray(rot, dtype=np.float64)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0.0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s])
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def rpy_to_matrix(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll): roll about x first, then pitch about y, then yaw about z (fixed axes)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def yaw_of(rot: np.ndarray) -> float:
    """Heading of a rotation: the angle of its x axis projected on the horizontal plane, rad."""
    return math.atan2(rot[1, 0], rot[0, 0])


def rotvec_to_matrix(rotvec_rad: np.ndarray) -> np.ndarray:
    """Rotation by |v| about v/|v| (Rodrigues)."""
    v = np.asarray(rotvec_rad, dtype=np.float64)
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        return np.eye(3)
    k = v / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * (kx @ kx)


def rotation_angle(rot_a: np.ndarray, rot_b: np.ndarray) -> float:
    """Angle of the rotation that takes a to b, rad."""
    cos = (np.trace(rot_a.T @ rot_b) - 1.0) / 2.0
    return math.acos(min(1.0, max(-1.0, cos)))


def transform(rot: np.ndarray, position_m: np.ndarray) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rot
    t[:3, 3] = position_m
    return t


def invert(t: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = t[:3, :3].T
    out[:3, 3] = -t[:3, :3].T @ t[:3, 3]
    return out


def angle_diff(a_rad: float, b_rad: float) -> float:
    """a - b wrapped to (-pi, pi]."""
    return math.remainder(a_rad - b_rad, math.tau)


# --- proto conversions ----------------------------------------------------------------------------------------
def pose_from_msg(pose: msgs.Pose) -> tuple[np.ndarray, np.ndarray]:
    """(position_m (3,), orientation_wxyz (4,)) of a umi.v1.Pose; an all-zero quaternion (unset) reads as identity."""
    p, q = pose.position_m, pose.orientation
    quat = np.array([q.w, q.x, q.y, q.z])
    if not quat.any():
        quat[0] = 1.0
    return np.array([p.x, p.y, p.z]), quat


def set_pose(pose: msgs.Pose, position_m, orientation_wxyz) -> None:
    pose.position_m.x, pose.position_m.y, pose.position_m.z = (float(v) for v in position_m)
    o = pose.orientation
    o.w, o.x, o.y, o.z = (float(v) for v in orientation_wxyz)


def set_twist(twist: msgs.Twist, linear_mps, angular_radps) -> None:
    twist.linear_mps.x, twist.linear_mps.y, twist.linear_mps.z = (float(v) for v in linear_mps)
    twist.angular_radps.x, twist.angular_radps.y, twist.angular_radps.z = (float(v) for v in angular_radps)


# --- float-only quaternion kernels (the compensator's inner loop) ---------------------------------------------
def quat_mul_f(a: tuple[float, float, float, float], b: tuple[float, float, float, float]):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_rotate_f(q: tuple[float, float, float, float], vx: float, vy: float, vz: float):
    """q v q* for a unit quaternion, without building a matrix."""
    w, x, y, z = q
    # t = 2 (q_vec x v); v' = v + w t + q_vec x t
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def quat_exp_f(wx: float, wy: float, wz: float, dt_s: float):
    """Unit quaternion of a rotation by angular velocity w (rad/s) held for dt_s."""
    angle = math.sqrt(wx * wx + wy * wy + wz * wz) * dt_s
    if angle < 1e-12:
        return (1.0, 0.0, 0.0, 0.0)
    s = math.sin(0.5 * angle) / (angle / dt_s)
    return (math.cos(0.5 * angle), wx * s, wy * s, wz * s)
