"""UMI's "relative" pose representation (facts/umi-formats.md), on numpy arrays.

Poses are 4x4 homogeneous transforms of the TCP in the task frame. The observation history and the actions are
expressed relative to the latest observed pose ``T_cur``: ``T_rel = inv(T_cur) @ T``; back to absolute:
``T = T_cur @ T_rel``. An action (and a low-dim pose observation) is 10 values: position (3), 6D rotation (first
two rows of the rotation matrix, 6), gripper width (1, metres).
"""

from __future__ import annotations

import numpy as np

from umi_traj.rotations import (
    matrix_from_rot6d,
    quat_angle,
    quat_from_matrix,
    quat_from_rotvec,
    quat_to_matrix,
    rot6d_from_matrix,
    se3_np,
)

ACTION_DIM = 10  # pos 3 + rot6d 6 + gripper width 1
POS, ROT6D, WIDTH = slice(0, 3), slice(3, 9), slice(9, 10)


def pose_from_rotvec(pos_m: np.ndarray, rotvec_rad: np.ndarray) -> np.ndarray:
    """UMI's dataset poses (eef_pos, eef_rot_axis_angle) -> (..., 4, 4)."""
    return se3_np(quat_to_matrix(quat_from_rotvec(np.asarray(rotvec_rad, dtype=np.float64))), pos_m)


def pose_from_quat(pos_m: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
    return se3_np(quat_to_matrix(quat_wxyz), pos_m)


def inverse(t: np.ndarray) -> np.ndarray:
    rot_t = np.swapaxes(t[..., :3, :3], -1, -2)
    return se3_np(rot_t, -(rot_t @ t[..., :3, 3:4])[..., 0])


def relative(t_cur: np.ndarray, t: np.ndarray) -> np.ndarray:
    """T relative to T_cur (T_cur (4, 4) or broadcastable against t (..., 4, 4))."""
    return inverse(t_cur) @ t


def absolute(t_cur: np.ndarray, t_rel: np.ndarray) -> np.ndarray:
    return t_cur @ t_rel


def to_pose9d(t: np.ndarray) -> np.ndarray:
    """(..., 4, 4) -> (..., 9): position and 6D rotation."""
    return np.concatenate((t[..., :3, 3], rot6d_from_matrix(t[..., :3, :3])), axis=-1)


def from_pose9d(p: np.ndarray) -> np.ndarray:
    p = np.asarray(p, dtype=np.float64)
    return se3_np(matrix_from_rot6d(p[..., 3:9]), p[..., :3])


def to_action(t_rel: np.ndarray, gripper_width_m: np.ndarray) -> np.ndarray:
    """Relative poses (..., 4, 4) and widths (...) -> actions (..., 10)."""
    return np.concatenate((to_pose9d(t_rel), np.asarray(gripper_width_m, dtype=np.float64)[..., None]), axis=-1)


def from_action(action: np.ndarray, t_cur: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Actions (..., 10) relative to T_cur -> absolute positions (..., 3), quaternions w, x, y, z (..., 4) and
    gripper widths (...): what an ee/trajectory waypoint carries."""
    action = np.asarray(action, dtype=np.float64)
    t = absolute(t_cur, from_pose9d(action[..., :9]))
    return t[..., :3, 3], quat_from_matrix(t[..., :3, :3]), action[..., 9]


def action_errors(predicted: np.ndarray, demonstrated: np.ndarray, steps: int) -> dict[str, float]:
    """Open-loop errors of predicted actions against the demonstrations' (both (B, horizon, 10), relative), over
    the first ``steps`` (those a server executes), in units: UMI's ``train_action_mse_error`` made readable.
    ``first_step_pos_err_m`` is step 0's position error: every demonstration's step 0 is the current pose, so it
    goes to 0 as the denoiser learns, whatever the multimodality of the later steps."""
    p, d = np.asarray(predicted, np.float64)[:, :steps], np.asarray(demonstrated, np.float64)[:, :steps]
    pos = np.linalg.norm(p[..., POS] - d[..., POS], axis=-1)
    angle = quat_angle(quat_from_matrix(matrix_from_rot6d(p[..., ROT6D])),
                       quat_from_matrix(matrix_from_rot6d(d[..., ROT6D])))
    return {"pos_err_m": float(pos.mean()), "first_step_pos_err_m": float(pos[:, 0].mean()),
            "orn_err_deg": float(np.degrees(angle).mean()),
            "width_err_m": float(np.abs(p[..., WIDTH] - d[..., WIDTH]).mean())}


def low_dim_obs(poses: np.ndarray, gripper_width_m: np.ndarray, start_pose: np.ndarray) -> dict[str, np.ndarray]:
    """UMI's low-dim observation of a pose history (oldest first, the current pose last), for training and
    serving alike: positions and 6D rotations relative to the current pose, the gripper widths (T, 1), and the
    rotations relative to the episode's start pose (6D)."""
    rel = relative(poses[-1], poses)
    return {
        "robot0_eef_pos": rel[:, :3, 3],
        "robot0_eef_rot_axis_angle": rot6d_from_matrix(rel[:, :3, :3]),
        "robot0_gripper_width": np.asarray(gripper_width_m, dtype=np.float64).reshape(len(poses), 1),
        "robot0_eef_rot_axis_angle_wrt_start": rot6d_from_matrix(relative(start_pose, poses)[:, :3, :3]),
    }
