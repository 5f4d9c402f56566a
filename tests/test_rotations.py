"""umi_traj.rotations' matrix conversions: quaternions from matrices (every pivot case) and the 6D rotation."""

from __future__ import annotations

import math

import numpy as np

from umi_traj.rotations import (
    matrix_from_rot6d,
    quat_from_axis_angle,
    quat_from_matrix,
    quat_to_matrix,
    rot6d_from_matrix,
)


def test_quat_from_matrix_inverts_quat_to_matrix_with_w_non_negative():
    q = np.random.default_rng(0).normal(size=(500, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    q = np.where(q[:, :1] < 0, -q, q)
    assert np.abs(quat_from_matrix(quat_to_matrix(q)) - q).max() < 1e-12


def test_quat_from_matrix_near_half_turns_uses_a_stable_pivot():
    # Half turns about x, y, z and a diagonal: w = 0, so the w pivot would divide by ~0.
    for axis in (np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0]), np.ones(3) / math.sqrt(3)):
        for angle in (math.pi, math.pi - 1e-7):
            q = quat_from_axis_angle(axis, angle)
            back = quat_from_matrix(quat_to_matrix(q))
            assert np.allclose(quat_to_matrix(back), quat_to_matrix(q), atol=1e-9)
            assert back[0] >= 0 and abs(np.linalg.norm(back) - 1) < 1e-12


def test_rot6d_is_the_first_two_rows_and_decodes_any_two_rows():
    q = np.random.default_rng(1).normal(size=(100, 4))
    r = quat_to_matrix(q / np.linalg.norm(q, axis=-1, keepdims=True))
    d6 = rot6d_from_matrix(r)
    assert np.allclose(d6[:, :3], r[:, 0]) and np.allclose(d6[:, 3:], r[:, 1])
    assert np.allclose(matrix_from_rot6d(d6), r)
    # A network's output is no exact pair of rows: Gram-Schmidt makes a rotation of it.
    noisy = matrix_from_rot6d(d6 * 1.3 + 0.01)
    assert np.allclose(noisy @ np.swapaxes(noisy, -1, -2), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(noisy), 1.0)
