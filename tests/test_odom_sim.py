"""The sim source: latency (a delay line on the truth's stamp), seeded noise, drift and jumps; and the service as
its own process fed with SimTruth messages published here (with and without latency compensation)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from helpers import wait_for
from odom_helpers import odom_process, wait_status

from umi_core import msgs
from umi_odom.geometry import pose_from_msg, quat_to_matrix, rotation_angle, rpy_to_matrix, set_pose, yaw_of
from umi_odom.sim_source import DelayLine, SimPerturber, SimSource, SimSourceConfig

STEP_NS = 10_000_000  # truth at 100 Hz in the unit tests


def _run(cfg: SimSourceConfig, seconds: float, seed: int = 1, moving: bool = True):
    """Perturbed poses of a base driving a slow arc; returns (stamps, true positions, true rots, est p, est rot,
    reset counts)."""
    pert = SimPerturber(cfg, seed)
    rows = []
    for k in range(int(seconds * 1e9 / STEP_NS)):
        t = k * STEP_NS * 1e-9
        p = np.array([0.2 * t, 0.1 * math.sin(t), 0.3]) if moving else np.array([1.0, 2.0, 0.3])
        r = rpy_to_matrix(0.0, 0.0, 0.2 * t if moving else 0.4)
        est_p, est_r = pert.apply(k * STEP_NS, p, r)
        rows.append((k * STEP_NS, p, r, est_p, est_r, pert.reset_count))
    return rows


def test_everything_but_latency_is_off_by_default():
    cfg = SimSourceConfig()
    assert cfg.latency_s > 0
    for _, p, r, est_p, est_r, resets in _run(cfg, 2.0):
        assert est_p == pytest.approx(p, abs=1e-12) and est_r == pytest.approx(r, abs=1e-12) and resets == 0


def test_noise_has_the_configured_spread_and_the_seed_repeats_it():
    cfg = SimSourceConfig(position_noise_m=0.01, orientation_noise_rad=0.02)
    rows = _run(cfg, 20.0)
    pos_err = np.array([est_p - p for _, p, _, est_p, _, _ in rows])
    rot_err = np.array([rotation_angle(r, est_r) for _, _, r, _, est_r, _ in rows])
    assert pos_err.std(axis=0) == pytest.approx([0.01] * 3, rel=0.1)
    assert abs(pos_err.mean()) < 0.001
    # The angle of a 3-D rotation vector with N(0, s) per axis has mean s * sqrt(8 / pi) (Maxwell).
    assert rot_err.mean() == pytest.approx(0.02 * math.sqrt(8 / math.pi), rel=0.1)
    again = _run(cfg, 20.0)
    assert all(np.array_equal(a[3], b[3]) for a, b in zip(rows, again, strict=True))
    other = _run(cfg, 20.0, seed=2)
    assert not np.array_equal(rows[-1][3], other[-1][3])


def test_drift_is_a_random_walk_in_x_y_yaw():
    cfg = SimSourceConfig(drift_xy_m_per_sqrt_s=0.02, drift_yaw_rad_per_sqrt_s=0.01)
    finals = []
    for seed in range(150):
        _, p, r, est_p, est_r, _ = _run(cfg, 4.0, seed=seed, moving=False)[-1]
        finals.append((*(est_p - p), math.remainder(yaw_of(est_r) - yaw_of(r), math.tau)))
    finals = np.array(finals)
    # After 4 s the walk's spread is rate * sqrt(4 s); z never drifts.
    assert finals[:, 0].std() == pytest.approx(0.04, rel=0.2)
    assert finals[:, 1].std() == pytest.approx(0.04, rel=0.2)
    assert np.all(finals[:, 2] == 0.0)
    assert finals[:, 3].std() == pytest.approx(0.02, rel=0.2)


def test_jumps_move_the_frame_rigidly_and_count_resets():
    cfg = SimSourceConfig(jump_every_s=1.0)
    rows = _run(cfg, 5.5)
    assert rows[-1][5] == 5  # at 1, 2, 3, 4 and 5 s
    # Between jumps the estimate is a fixed rigid transform of the truth.
    segment = [row for row in rows if row[5] == 2]
    offsets = [est_r @ r.T for _, _, r, _, est_r, _ in segment]
    assert all(o == pytest.approx(offsets[0], abs=1e-9) for o in offsets)
    translations = [est_p - o @ p for (_, p, _, est_p, _, _), o in zip(segment, offsets, strict=True)]
    assert all(t == pytest.approx(translations[0], abs=1e-9) for t in translations)


def test_jump_size_is_trainings_transport_noise():
    cfg = SimSourceConfig(jump_every_s=0.01)  # a jump at every truth message
    pert = SimPerturber(cfg, 3)
    p, r = np.array([1.0, -1.0, 0.3]), np.eye(3)
    last_p, last_r = pert.apply(0, p, r)
    steps, yaws = [], []
    for k in range(1, 1500):
        est_p, est_r = pert.apply(k * STEP_NS, p, r)
        steps.append(est_p - last_p)
        yaws.append(math.remainder(yaw_of(est_r) - yaw_of(last_r), math.tau))
        last_p, last_r = est_p, est_r
    assert np.std(steps, axis=0) == pytest.approx([0.1, 0.1, 0.01], rel=0.1)
    assert np.std(yaws) == pytest.approx(0.5, rel=0.1)
    assert pert.reset_count == 1499


def test_delay_line_releases_in_due_order_and_keeps_the_newest_when_full():
    line = DelayLine(max_items=3)
    for due, item in ((30, "c"), (10, "a"), (20, "b"), (20, "b2")):
        line.push(due, item)
    assert line.overflowed == 1 and len(line) == 3
    assert line.pop_due(15) == [] and line.next_due_ns() == 20
    assert line.pop_due(25) == ["b", "b2"] and line.pop_due(100) == ["c"]


def test_latency_zero_publishes_at_once_with_the_truths_stamp_and_twist():
    got = []
    source = SimSource(SimSourceConfig(latency_s=0.0), bus=None, emit=got.append)
    truth = msgs.SimTruth()
    truth.header.stamp_ns = 123_456_789
    set_pose(truth.base_in_world, (1.0, 2.0, 0.3), (math.cos(0.2), 0.0, 0.0, math.sin(0.2)))
    truth.base_twist.linear_mps.x = 0.4
    source.on_truth(truth)
    (m,) = got
    assert m.stamp_ns == 123_456_789 and m.linear_mps[0] == 0.4
    assert m.position_m == pytest.approx([1.0, 2.0, 0.3]) and yaw_of(quat_to_matrix(m.orientation_wxyz)) == \
        pytest.approx(0.4)


def _publish_truth(pub, n: int, period_s: float, x0: float = 0.0) -> list[int]:
    stamps = []
    truth = msgs.SimTruth()
    for k in range(n):
        stamp_ns = time.time_ns()
        set_pose(truth.base_in_world, (x0 + 0.001 * k, 0.0, 0.3), (1.0, 0.0, 0.0, 0.0))
        pub.publish(truth, stamp_ns=stamp_ns)
        stamps.append(stamp_ns)
        time.sleep(period_s)
    return stamps


def test_service_delays_sim_truth_and_counts_jumps(tmp_path):
    params = {"source": "sim", "sim": {"latency_s": 0.1, "jump_every_s": 0.5, "seed": 7}}
    with odom_process(tmp_path, "s1", params) as (proc, bus, statuses):
        poses: list[tuple[int, msgs.BasePose]] = []
        bus.subscriber("odom/pose", lambda m: poses.append((time.time_ns(), m)))
        pub = bus.publisher("sim/truth")
        stamps = _publish_truth(pub, 200, 0.005)
        wait_for(lambda: len(poses) >= 190, 15.0, what="delayed poses")
        by_stamp = set(stamps)
        ages_s = [(received - m.header.stamp_ns) * 1e-9 for received, m in poses]
        assert all(m.header.stamp_ns in by_stamp for _, m in poses)  # stamped when the truth was true
        assert np.median(ages_s) == pytest.approx(0.1, abs=0.03) and min(ages_s) > 0.09
        assert all(m.estimated_latency_s == pytest.approx(0.1, abs=0.05) for _, m in poses[-20:])
        assert all(m.source == msgs.BasePose.SOURCE_SIM_TRUTH for _, m in poses)
        assert poses[-1][1].reset_count >= 1  # ~1 s of truth with a jump every 0.5 s
        status = wait_status(statuses, lambda m: m.get("sim_released", 0) >= len(poses), 10.0, "sim counts")
        assert status.metrics["sim_seed"] == 7 and status.metrics["published"] == status.metrics["sim_released"]
        assert proc.poll() is None


def test_service_with_compensation_predicts_from_joint_states(tmp_path):
    params = {"source": "sim", "sim": {"latency_s": 0.1}, "compensation": {"enabled": True}}
    with odom_process(tmp_path, "s2", params) as (_proc, bus, statuses):
        from umi_robots import load_spec

        spec = load_spec()
        poses: list[msgs.BasePose] = []
        bus.subscriber("odom/pose", poses.append)
        truth_pub, joints_pub = bus.publisher("sim/truth"), bus.publisher("joints/state")
        js = msgs.JointState(joint_order_crc32=spec.joint_order_crc32)
        js.position_rad.extend(spec.default_joint_pos_rad)
        js.velocity_radps.extend([0.0] * spec.n_joints)  # standing still: the prediction is the measurement
        js.imu.orientation.w = 1.0
        js.foot_contact.extend([True] * len(spec.foot_geoms))
        truth = msgs.SimTruth()
        set_pose(truth.base_in_world, (1.0, 2.0, 0.3), (1.0, 0.0, 0.0, 0.0))
        bad = msgs.JointState()
        bad.position_rad.extend([0.0] * 3)  # wrong length: counted, not used
        for k in range(150):
            # Stamps given each time: a reused message keeps the stamp_ns of its first publication otherwise.
            joints_pub.publish(js, stamp_ns=time.time_ns())
            if k % 3 == 0:
                truth_pub.publish(truth, stamp_ns=time.time_ns())
            if k % 50 == 0:
                joints_pub.publish(bad)
            time.sleep(0.005)
        wait_for(lambda: sum(p.source == msgs.BasePose.SOURCE_PREDICTED for p in poses) >= 20, 15.0,
                 what="predicted poses")
        predicted = [p for p in poses if p.source == msgs.BasePose.SOURCE_PREDICTED]
        for p in predicted[-10:]:
            position, _ = pose_from_msg(p.base_in_task)
            assert position == pytest.approx([1.0, 2.0, 0.3], abs=1e-9)
            assert p.estimated_latency_s < 0.05  # as old as the newest joint state, not as the 0.1 s truth
        status = wait_status(statuses, lambda m: m.get("compensation_predictions", 0) >= 20, 10.0, "predictions")
        assert status.metrics["compensation_joint_state_bad_length"] >= 1
