"""The WBC runtime's trajectory buffer: validation, interpolation, replacing the future with a blend."""

from __future__ import annotations

import numpy as np
import pytest

from umi_traj.rotations import quat_angle, quat_from_axis_angle
from umi_wbc.trajectory_buffer import TrajectoryBuffer, TrajectoryRejected, validate

Z = np.array([0.0, 0.0, 1.0])
IDENT = np.array([1.0, 0.0, 0.0, 0.0])


def line(t0: float, t1: float, n: int, x0: float, x1: float, yaw0: float = 0.0, yaw1: float = 0.0, width=0.05):
    t = np.linspace(t0, t1, n)
    a = np.linspace(0.0, 1.0, n)
    pos = np.stack((x0 + a * (x1 - x0), np.zeros(n), np.full(n, 0.5)), axis=-1)
    quat = quat_from_axis_angle(Z, yaw0 + a * (yaw1 - yaw0))
    return validate(t, pos, quat, np.full(n, width))


@pytest.mark.parametrize(("args", "words"), [
    (([], np.zeros((0, 3)), np.zeros((0, 4)), []), "no waypoints"),
    (([0.0, 1.0], np.zeros((2, 3)), [IDENT, IDENT], [0.0]), "disagree in length"),
    (([0.0, np.nan], np.zeros((2, 3)), [IDENT, IDENT], [0.0, 0.0]), "time is not finite"),
    (([0.0, 1.0], [[0, 0, 0], [np.inf, 0, 0]], [IDENT, IDENT], [0.0, 0.0]), "position is not finite"),
    (([0.0, 0.0], np.zeros((2, 3)), [IDENT, IDENT], [0.0, 0.0]), "strictly increasing"),
    (([0.0, 1.0], np.zeros((2, 3)), [IDENT, 2 * IDENT], [0.0, 0.0]), "unit quaternion"),
])
def test_bad_chunks_are_rejected_with_the_reason(args, words):
    with pytest.raises(TrajectoryRejected, match=words):
        validate(*args)


def test_sampling_interpolates_and_holds_the_ends():
    buf = TrajectoryBuffer()
    buf.replace(line(10.0, 11.0, 3, 0.0, 1.0, 0.0, 1.0), now_s=10.0)
    pos, quat, width = buf.sample([9.0, 10.25, 10.5, 12.0])
    np.testing.assert_allclose(pos[:, 0], [0.0, 0.25, 0.5, 1.0])
    np.testing.assert_allclose(quat_angle(quat, IDENT), [0.0, 0.25, 0.5, 1.0], atol=1e-9)  # slerp: angle linear
    np.testing.assert_allclose(width, 0.05)
    assert buf.end_s == 11.0


def test_a_new_chunk_is_blended_in_over_the_smoothing_time():
    buf = TrajectoryBuffer(smoothing_s=0.1)
    buf.replace(line(0.0, 2.0, 201, 0.0, 0.0), now_s=0.0)  # hold x = 0
    buf.replace(line(0.5, 2.0, 16, 1.0, 1.0, 0.5, 0.5, width=0.08), now_s=1.0)  # jump to x = 1, yaw 0.5
    times = np.array([0.9, 1.0, 1.05, 1.1, 1.5])
    pos, quat, width = buf.sample(times)
    assert pos[0, 0] == 0.0 and pos[1, 0] == 0.0  # the past and "now" are the old path: no step
    assert pos[2, 0] == pytest.approx(0.5, abs=1e-9)  # smoothstep's midpoint
    np.testing.assert_allclose(pos[3:, 0], 1.0)
    np.testing.assert_allclose(quat_angle(quat[3:], IDENT), 0.5, atol=1e-9)
    np.testing.assert_allclose(width[3:], 0.08)
    x = buf.sample(np.linspace(1.0, 1.1, 21))[0][:, 0]
    assert (np.diff(x) >= -1e-12).all()  # monotonic from old to new


def test_without_smoothing_the_chunk_takes_over_at_once_and_history_stays():
    buf = TrajectoryBuffer(smoothing_s=0.0)
    buf.replace(line(0.0, 2.0, 21, 0.0, 0.0), now_s=0.0)
    buf.replace(line(1.0, 2.0, 11, 1.0, 1.0), now_s=1.0)
    pos = buf.sample([0.5, 1.0, 1.5])[0]
    np.testing.assert_allclose(pos[:, 0], [0.0, 1.0, 1.0])


def test_a_chunk_ending_inside_the_blend_window_ends_on_its_last_pose():
    buf = TrajectoryBuffer(smoothing_s=0.2)
    buf.hold(0.0, [0.0, 0.0, 0.5], IDENT, 0.0)
    buf.replace(line(0.0, 0.05, 2, 1.0, 1.0), now_s=0.0)
    assert buf.end_s == pytest.approx(0.2)
    assert buf.sample([0.2, 5.0])[0][:, 0] == pytest.approx([1.0, 1.0])


def test_hold_is_a_single_pose_forever():
    buf = TrajectoryBuffer()
    assert buf.empty and buf.end_s == float("inf")
    buf.hold(3.0, [0.1, 0.2, 0.3], IDENT, 0.04)
    pos, quat, width = buf.sample([0.0, 3.0, 100.0])
    np.testing.assert_allclose(pos, [[0.1, 0.2, 0.3]] * 3)
    assert buf.end_s == 3.0


def test_the_control_steps_rotation_matrices_equal_the_sampled_quaternions():
    """sample_rotations (scalar slerp + matrix, the control path) = quat_to_matrix(sample()): random orientations
    (half of them in the other hemisphere: the short way round), repeated ones (the small-angle branch), times
    before, inside and after the span, and a one-pose buffer."""
    from umi_traj.rotations import quat_to_matrix

    rng = np.random.default_rng(3)
    n = 40
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=-1, keepdims=True)
    quat[10:14] = quat[9]  # identical neighbours
    quat[20] = -quat[19]  # the same rotation, the other sign
    buf = TrajectoryBuffer(0.0)
    buf.replace(validate(np.arange(n) * 0.05, rng.normal(size=(n, 3)), quat, rng.uniform(0, 0.08, n)), 0.0)
    times = np.concatenate(([-1.0, 0.0], rng.uniform(0, 2.0, 30), [0.5, 0.52, 1.95, 5.0]))
    pos, q, width = buf.sample(times)
    pos2, rot, width2 = buf.sample_rotations(times)
    assert np.allclose(pos2, pos, atol=1e-12) and np.allclose(width2, width, atol=1e-12)
    assert np.allclose(rot, quat_to_matrix(q), atol=1e-9)
    one = TrajectoryBuffer()
    one.hold(0.0, [0.1, 0.2, 0.3], quat[5], 0.04)
    pos1, rot1, width1 = one.sample_rotations(np.array([-0.5, 0.0, 3.0]))
    assert np.allclose(pos1, [[0.1, 0.2, 0.3]] * 3) and np.allclose(width1, 0.04)
    assert np.allclose(rot1, quat_to_matrix(quat[5])[None].repeat(3, 0), atol=1e-12)
