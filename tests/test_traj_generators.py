"""umi_traj generators: deterministic, valid, inside their workspaces, and with the speed profiles they claim."""

from __future__ import annotations

import math

import numpy as np
import pytest

from umi_traj.generators import (
    DEFAULT_COUNT,
    GENERATOR_VERSION,
    KINDS,
    MOVE_PEAK_RADPS,
    RANDOM,
    REACH_MPS,
    REORIENT,
    TOSS,
    WORKSPACE_M,
    generate,
)
from umi_traj.motion import MotionBuilder, eval_quintic, min_jerk_phase, quintic_coefficients
from umi_traj.rotations import (
    Q_TCP_FORWARD,
    angular_speed_radps,
    linear_speed_mps,
    quat_angle,
    quat_to_matrix,
    tcp_orientation,
)

COUNT = 24  # per kind: enough draws to hit the ranges' corners often, small enough for a fast test


@pytest.fixture(scope="module")
def sets():
    return {kind: generate(kind, COUNT if kind != "random" else 12, seed=7) for kind in KINDS}


def _i(tr, t_s: float) -> int:
    return int(round(t_s * 200.0))


# -- minimum-jerk primitives ----------------------------------------------------------------------------------------
def test_quintic_meets_its_boundary_conditions():
    rng = np.random.default_rng(3)
    p0, v0, a0, p1, v1, a1 = rng.normal(size=(6, 3))
    c = quintic_coefficients(p0, v0, a0, p1, v1, a1, 0.7)
    p, v, a = eval_quintic(c, np.array([0.0, 1.0]), 0.7)
    np.testing.assert_allclose(p, [p0, p1], atol=1e-12)
    np.testing.assert_allclose(v, [v0, v1], atol=1e-12)
    np.testing.assert_allclose(a, [a0, a1], atol=1e-11)


def test_min_jerk_move_starts_and_ends_at_rest_with_a_bell_shaped_speed():
    tau = np.linspace(0, 1, 2001)
    c = quintic_coefficients(0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0)
    p, v, a = eval_quintic(c, tau, 1.0)
    np.testing.assert_allclose(p[:, 0], min_jerk_phase(tau), atol=1e-12)
    assert v[0, 0] == pytest.approx(0.0, abs=1e-12) and v[-1, 0] == pytest.approx(0.0, abs=1e-12)
    assert a[0, 0] == pytest.approx(0.0, abs=1e-12) and a[-1, 0] == pytest.approx(0.0, abs=1e-12)
    assert v[:, 0].max() == pytest.approx(1.875) and tau[np.argmax(v[:, 0])] == pytest.approx(0.5)
    assert np.all(np.diff(v[:1001, 0]) >= 0) and np.all(np.diff(v[1000:, 0]) <= 0)  # one hump


def test_builder_channels_line_up_and_snap_to_the_grid():
    b = MotionBuilder(np.array([0, 0, 0.4]), Q_TCP_FORWARD, 0.08, 200.0)
    b.move([0.2, 0.0, 0.4], 0.5012)  # snapped to 0.5 s
    b.rotate(tcp_orientation(0.5), 0.3)
    t = b.sync()
    assert t == pytest.approx(0.5)
    b.grip_to(0.02, 0.4)
    b.sync()
    time_s, pos, quat, width = b.sample()
    assert len(time_s) == 181 and time_s[-1] == pytest.approx(0.9)
    v = linear_speed_mps(pos, time_s)
    assert v[100] < 1e-3 and v[-1] < 1e-9 and v[50] == pytest.approx(1.875 * 0.2 / 0.5, rel=1e-3)
    np.testing.assert_allclose(pos[100:], np.repeat([[0.2, 0.0, 0.4]], 81, axis=0), atol=1e-12)
    assert width[100] == pytest.approx(0.08) and width[-1] == pytest.approx(0.02)
    assert float(quat_angle(quat[60], tcp_orientation(0.5))) < 1e-12


# -- every kind -------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", list(KINDS))
def test_deterministic_per_seed_and_independent_of_count(kind):
    a = generate(kind, 2, seed=11)
    b = generate(kind, 2, seed=11)
    c = generate(kind, 3, seed=11)
    d = generate(kind, 2, seed=12)
    for f in ("time_s", "pos_m", "quat_wxyz", "gripper_width_m", "starts"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert a.meta == b.meta
    np.testing.assert_array_equal(a.pos_m, c.pos_m[: len(a.pos_m)])
    assert not np.array_equal(a.pos_m[: min(len(a.pos_m), len(d.pos_m))], d.pos_m[: min(len(a.pos_m), len(d.pos_m))])


@pytest.mark.parametrize("kind", list(KINDS))
def test_valid_finite_unit_and_inside_the_workspace(kind, sets):
    ts = sets[kind]
    ts.validate(kind)  # finite, unit, sign-continuous, start xy (0, 0), time from 0
    assert np.isfinite(ts.pos_m).all() and np.isfinite(ts.quat_wxyz).all()
    np.testing.assert_allclose(np.linalg.norm(ts.quat_wxyz, axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(np.diff(ts.time_s[ts.starts[0]:ts.starts[1]]), 0.005, atol=1e-12)
    lo = np.array([b[0] for b in WORKSPACE_M[kind]])
    hi = np.array([b[1] for b in WORKSPACE_M[kind]])
    assert np.all(ts.pos_m.min(axis=0) >= lo - 1e-6), (ts.pos_m.min(axis=0), lo)
    assert np.all(ts.pos_m.max(axis=0) <= hi + 1e-6), (ts.pos_m.max(axis=0), hi)
    assert ts.gripper_width_m.min() >= 0.0 and ts.gripper_width_m.max() <= 0.088 + 1e-7
    assert ts.meta["kind"] == kind and ts.meta["seed"] == 7 and ts.meta["sample_rate_hz"] == 200.0
    assert ts.meta["generator"]["ranges"] and len(ts.meta["trajectories"]) == len(ts)
    if kind != "random":
        # The brief's workspace: 0.3-0.7 m high (tables a little lower), within ~0.5 m of the origin horizontally.
        assert ts.pos_m[:, 2].min() >= 0.2 and np.linalg.norm(ts.pos_m[:, :2], axis=1).max() <= 0.6


@pytest.mark.parametrize("kind", ["toss", "pick", "push", "reorient"])
def test_human_like_moves_start_and_end_at_rest(kind, sets):
    rest_events = {"grasp_s", "windup_s", "lift_s", "place_s", "open_end_s", "contact_s", "push_start_s",
                   "push_end_s", "rotations_start_s", "rotations_end_s", "rest_s", "follow_through_end_s"}
    for tr in sets[kind]:
        v = linear_speed_mps(tr.pos_m, tr.time_s)
        w = angular_speed_radps(tr.quat_wxyz, tr.time_s)
        assert v[0] < 1e-9 and v[-1] < 1e-9 and w[0] < 1e-6 and w[-1] < 1e-6
        events = {k: t for k, t in tr.info["events_s"].items() if k in rest_events}
        assert events
        for name, t in events.items():
            # At rest (exactly, at the knot); central differences read up to a few mm/s after a sharp stop
            # (the toss's follow-through: 2-3 m/s to rest in 0.10-0.14 s: about 1 cm/s).
            assert v[_i(tr, t)] < 2e-2, (kind, name, v[_i(tr, t)])
        # Reaches are human speed (min-jerk peak 1.875 x the mean); only the throw is faster.
        fast = v > 1.875 * REACH_MPS[1] + 1e-6
        if kind == "toss":
            ev = tr.info["events_s"]
            assert not fast[: _i(tr, ev["throw_start_s"])].any() and not fast[_i(tr, ev["follow_through_end_s"]):].any()
        else:
            assert not fast.any(), v.max()
        assert w.max() <= MOVE_PEAK_RADPS + 1e-3


def test_durations_are_realistic(sets):
    d = {kind: ts.durations_s for kind, ts in sets.items()}
    assert d["toss"].min() >= 4.0 and d["toss"].max() <= 8.0
    np.testing.assert_allclose(d["random"], 15.0)
    for kind in ("pick", "push", "reorient"):
        assert d[kind].min() >= 4.0 and d[kind].max() <= 20.0, (kind, d[kind])
    assert DEFAULT_COUNT["random"] == 400


def test_toss_peaks_at_2_to_3_mps_at_release_as_the_gripper_opens(sets):
    for tr in sets["toss"]:
        v = linear_speed_mps(tr.pos_m, tr.time_s)
        ev = tr.info["events_s"]
        r = _i(tr, ev["release_s"])
        # The peak is the release (central differences may read the sample before it higher by a few mm/s: the
        # follow-through decelerates harder than the throw accelerated).
        assert abs(int(np.argmax(v)) - r) <= 1 and v[r] >= v.max() - 5e-3
        assert 2.0 <= v[r] <= 3.0
        assert v[r] == pytest.approx(tr.info["params"]["release_speed_mps"], rel=5e-3)
        w = tr.gripper_width_m
        g = _i(tr, ev["grasp_s"])
        assert w[g + 100] < w[0] - 0.01  # closed on the object after the grasp
        assert np.all(w[g + 100 : r + 1] == w[r])  # held closed until release ...
        assert np.all(np.diff(w[r : r + 20]) > 0)  # ... and opening from the release sample on
        # The throw goes forward and up; the wind-up was back and down from the lift.
        p = tr.pos_m
        wu, t0 = _i(tr, ev["windup_s"]), _i(tr, ev["throw_start_s"])
        assert p[r, 0] > p[t0, 0] + 0.15 and p[r, 2] > p[t0, 2]
        assert p[wu, 0] < p[g, 0] - 0.1
        # The wrist snap (the only rotation between the wind-up and the settle) peaks at the release.
        om = angular_speed_radps(tr.quat_wxyz, tr.time_s)
        assert abs(wu + int(np.argmax(om[wu : _i(tr, ev["rest_s"]) - 1])) - r) <= 1


def test_pick_closes_then_opens_at_the_place(sets):
    for tr in sets["pick"]:
        ev = tr.info["events_s"]
        w = tr.gripper_width_m
        g, p = _i(tr, ev["grasp_s"]), _i(tr, ev["place_s"])
        obj = tr.info["params"]["object_m"]
        np.testing.assert_allclose(tr.pos_m[g], obj, atol=1e-6)  # grasped where the object is
        assert w[g] == pytest.approx(w[0]) and w[g + 120] < w[0] - 0.01
        assert np.all(w[g + 120 : p + 1] == w[p]) and w[_i(tr, ev["open_end_s"])] == pytest.approx(w[0], abs=1e-7)
        assert np.linalg.norm(tr.pos_m[p, :2] - np.array(obj[:2])) >= 0.15 - 1e-6  # carried somewhere else
        assert tr.pos_m[_i(tr, ev["lift_s"]), 2] > obj[2] + 0.1


def test_push_is_slow_and_on_the_table_plane(sets):
    curved = 0
    for tr in sets["push"]:
        ev, prm = tr.info["events_s"], tr.info["params"]
        v = linear_speed_mps(tr.pos_m, tr.time_s)
        a, b = _i(tr, ev["push_start_s"]), _i(tr, ev["push_end_s"])
        c0, c1 = _i(tr, ev["cruise_start_s"]), _i(tr, ev["cruise_end_s"])
        assert 0.05 <= prm["push_speed_mps"] <= 0.2
        assert v[a : b + 1].max() <= prm["push_speed_mps"] + 1e-4  # no overshoot above the push speed
        np.testing.assert_allclose(v[c0 + 1 : c1], prm["push_speed_mps"], rtol=1e-3)  # cruise at that speed
        assert np.ptp(tr.pos_m[a : b + 1, 2]) < 1e-6  # along the table plane
        path = np.sum(np.linalg.norm(np.diff(tr.pos_m[a : b + 1], axis=0), axis=1))
        assert path == pytest.approx(prm["push_length_m"], rel=1e-3) and 0.14 <= path <= 0.36
        assert tr.gripper_width_m[a : b + 1].max() <= 0.01 + 1e-7  # fingers closed
        curved += prm["curvature_per_m"] != 0.0
    assert 0 < curved < len(sets["push"])  # both straight and curved pushes


def test_reorient_rotates_precisely_with_small_position_changes(sets):
    for tr in sets["reorient"]:
        ev, prm = tr.info["events_s"], tr.info["params"]
        r0, r1 = _i(tr, ev["rotations_start_s"]), _i(tr, ev["rotations_end_s"])
        q_home = tr.quat_wxyz[r0]
        assert 2 <= len(prm["rotations"]) <= 4
        for rot in prm["rotations"]:
            assert rot["angle_deg"] <= REORIENT["rotation_deg"][1] + 1e-6
        assert max(r["angle_deg"] for r in prm["rotations"]) >= 25.0
        assert float(quat_angle(q_home, tr.quat_wxyz[r0:r1 + 1]).max()) <= math.radians(90.0) + 1e-4
        work = np.array(prm["work_point_m"])
        assert np.linalg.norm(tr.pos_m[r0:r1 + 1] - work, axis=1).max() <= REORIENT["max_from_work_point_m"] + 1e-6
        axes = {r["axis"] for r in prm["rotations"]}
        assert axes - {"home"}


def test_random_follows_the_official_ablation(sets):
    ts = sets["random"]
    lo, hi = np.array(RANDOM["pos_low_m"]), np.array(RANDOM["pos_high_m"])
    assert np.all(ts.pos_m >= lo - 1e-6) and np.all(ts.pos_m <= hi + 1e-6)
    for tr in ts:
        assert len(tr) == 3001 and tr.duration_s == pytest.approx(15.0)
        np.testing.assert_allclose(tr.pos_m[0], RANDOM["start_m"], atol=1e-7)
        assert float(quat_angle(tr.quat_wxyz[0], Q_TCP_FORWARD)) < 1e-6
        v = linear_speed_mps(tr.pos_m, tr.time_s)
        w = angular_speed_radps(tr.quat_wxyz, tr.time_s)
        # Constant-speed moves: never above the bounds; below the lower bound only at a waypoint's corner samples.
        assert v.max() <= RANDOM["speed_mps"][1] + 1e-4 and w.max() <= RANDOM["angular_speed_radps"][1] + 1e-4
        assert np.mean(v >= RANDOM["speed_mps"][0] - 1e-4) > 0.95
        assert np.mean(w >= RANDOM["angular_speed_radps"][0] - 1e-4) > 0.95
        assert np.all(tr.gripper_width_m == 0.0)
    # Speeds spread over the range, as drawn uniformly per move.
    v_all = np.concatenate([linear_speed_mps(tr.pos_m, tr.time_s) for tr in ts])
    assert np.quantile(v_all, 0.1) < 0.5 and np.quantile(v_all, 0.9) > 1.2


def test_duration_option_holds_or_cuts():
    held = generate("pick", 2, seed=1, duration_s=12.0)
    assert np.allclose(held.durations_s, 12.0)
    natural = generate("pick", 2, seed=1)
    n = natural.lengths[0]
    np.testing.assert_array_equal(held[0].pos_m[:n], natural[0].pos_m)
    assert np.all(held[0].pos_m[n:] == natural[0].pos_m[-1])
    cut = generate("toss", 1, seed=1, duration_s=3.0)
    assert cut.durations_s[0] == pytest.approx(3.0)
    assert generate("random", 1, seed=1, duration_s=2.0).durations_s[0] == pytest.approx(2.0)
    with pytest.raises(ValueError, match="unknown trajectory kind 'wave'"):
        generate("wave", 1)


def test_an_earlier_generator_version_makes_its_trajectories_again():
    """Version 2's held-out tosses are what committed results were evaluated on (docs/results/wbc/h200_v2_1450it/,
    the issue's eval_toss.json until the version-3 default): generate(..., version=2) makes them again. The pinned
    values are those version 2's own code (commit 613fad8) made for seed 1; version 3's wind-up is pitched down,
    version 2's cocked up."""
    v2 = generate("toss", 2, seed=1, version=2)
    assert v2.meta["generator"]["version"] == 2 and "--generator-version 2" in v2.meta["source"]
    assert v2.info(0)["events_s"] == {"grasp_s": 1.675, "windup_s": 3.62, "release_s": 4.12,
                                      "throw_start_s": 3.885, "follow_through_end_s": 4.255, "rest_s": 5.195}
    np.testing.assert_allclose(v2.info(1)["params"]["release_m"], [0.12322894383314006, -0.08312705605283349,
                                                                   0.5086774360444174], rtol=0, atol=1e-12)
    v3 = generate("toss", 2, seed=1)
    assert v3.meta["generator"]["version"] == GENERATOR_VERSION == 3
    for ts, lo_deg, hi_deg in ((v2, -25.0, 0.0), (v3, 40.0, 55.0)):
        for k in range(len(ts)):
            rot = quat_to_matrix(ts.sample(k, ts.info(k)["events_s"]["windup_s"]).quat_wxyz.reshape(4))
            pitch_down_deg = np.degrees(np.arcsin(-rot[2, 2]))  # the gripper's axis (z) below the horizontal
            assert lo_deg - 1e-6 <= pitch_down_deg <= hi_deg + 1e-6, (ts.meta["generator"]["version"], pitch_down_deg)
    # Pick, push and reorient did not change in version 3.
    np.testing.assert_array_equal(generate("pick", 1, seed=1, version=2).pos_m, generate("pick", 1, seed=1).pos_m)
    with pytest.raises(ValueError, match="generator version 1 cannot be made again"):
        generate("toss", 1, version=1)


def test_the_toss_window_lies_within_the_arms_reach_from_the_standing_start():
    """Since version 2 the toss keeps to an x window (TOSS's min_windup_x_m .. max_forward_x_m) that the arm reaches
    with the legs planted: arm configurations sampled on the robot's MJCF, the trunk level at the task frame's robot
    start, reach beyond the follow-through's limit (0.35-0.55 m high, ahead of the robot) and, the gripper pointing
    forward, the wind-up's limit (each event's whole pose: tests/test_reach.py). A sample's reach is one the arm
    has (seeded: the same samples every run). A robot model whose arm reaches less would fail here, not in
    training."""
    from umi_robots import load_spec
    from umi_robots.go2_arx5.spec import ARM_JOINTS
    from umi_robots.reach import ArmReach
    from umi_traj.trajset import ROBOT_BASE_START_M

    arm = ArmReach(load_spec(), ARM_JOINTS, ROBOT_BASE_START_M)  # its forward kinematics, trunk at the start
    samples = np.random.default_rng(0).uniform(arm.lo, arm.hi, size=(50000, 6))
    pos, axis = np.zeros((len(samples), 3)), np.zeros((len(samples), 3))
    for k, q in enumerate(samples):
        pos[k], rot = arm.tcp_pose(q)
        axis[k] = rot[:, 2]  # z: out of the gripper
    ahead = (np.abs(pos[:, 1]) < 0.05) & (pos[:, 2] > 0.35) & (pos[:, 2] < 0.55)
    assert pos[ahead, 0].max() >= TOSS["max_forward_x_m"] + 0.04  # full extension: the trunk's lean is spare
    near_windup = ahead & (np.abs(pos[:, 0] - TOSS["min_windup_x_m"]) < 0.03) & (axis[:, 0] > 0.3)
    assert near_windup.sum() >= 5
