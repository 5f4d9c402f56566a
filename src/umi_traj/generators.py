"""Manipulation-style TCP trajectories for WBC training when real UMI data is out of reach.

Each kind is a short script of human-like moves (minimum-jerk pieces, umi_traj.motion) whose parameters are
drawn per trajectory from the ranges below; the ranges are written into the file's meta, so a set says how it
was made. Trajectory k of (kind, seed) is the same whatever the count (one child seed per trajectory).

Task frame as in umi_traj.trajset: start xy (0, 0), z above the floor, robot base 0.5 m behind (-x). Speeds are
human reaching speeds (mean 0.3-0.5 m/s over a reach, peak 1.875x that), slower near contact.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from umi_robots.go2_arx5.spec import SPEC
from umi_traj.motion import MotionBuilder
from umi_traj.rotations import (
    Q_TCP_FORWARD,
    quat_angle,
    quat_from_axis_angle,
    quat_from_euler_sxyz,
    quat_mul,
    tcp_orientation,
)
from umi_traj.trajset import DEFAULT_RATE_HZ, ROBOT_BASE_START_M, TrajectorySet, default_meta

# 2: the toss kept within the arm's reach from the standing start (its x window below; 1 threw up to 0.5 m ahead).
# 3: the toss's wind-up turned to a pose the arm reaches there (wrist flexed down, not cocked up; further ahead).
GENERATOR_VERSION = 3
GRIPPER_MAX_M = SPEC.gripper_width_range_m[1]
# Mean speed of a reach; the minimum-jerk peak is 1.875x this (human reaching peaks below ~1 m/s).
REACH_MPS = (0.3, 0.5)
APPROACH_CONTACT_MPS = (0.1, 0.2)  # descending onto an object or a table: slower, as people do near contact
# Peak angular speed of a minimum-jerk pose move (1.875x its mean): moves that turn the wrist far take longer.
# The official random set's upper angular speed, and below the ARX5 wrist's 4.5-5 rad/s.
MOVE_PEAK_RADPS = 3.0
MIN_JERK_PEAK_OVER_MEAN = 1.875  # max of d/dtau (10 tau^3 - 15 tau^4 + 6 tau^5), at tau = 1/2

# Shared by the structured kinds: where a demonstration starts and ends.
_COMMON = {
    "start_z_m": (0.40, 0.50),
    "start_pitch_down_deg": (20.0, 40.0),
    "open_width_m": (0.075, GRIPPER_MAX_M),
    "object_width_m": (0.02, 0.06),
    "gripper_close_s": (0.3, 0.5),
    "pause_s": (0.2, 0.6),
    "reach_mean_mps": REACH_MPS,
    "contact_mean_mps": APPROACH_CONTACT_MPS,
    "rest_x_m": (0.0, 0.15),
    "rest_y_m": (-0.1, 0.1),
}

TOSS = {
    **_COMMON,
    "object_x_m": (0.05, 0.20),
    "object_y_m": (-0.15, 0.15),
    "grasp_z_m": (0.28, 0.36),
    "hover_above_m": (0.08, 0.12),
    "grasp_pitch_down_deg": (40.0, 65.0),
    "lift_m": (0.08, 0.12),
    "windup_back_m": (0.12, 0.22),
    "windup_down_m": (0.0, 0.06),
    "windup_min_z_m": 0.34,
    "windup_s": (0.6, 1.0),
    # An underhand wind-up: the wrist flexed, the gripper pitched down. Version 2 cocked it up 0-25 deg, a pose the
    # ARX5 does not reach near the trunk (1 in 100 wind-ups; tools/reach_check.py, docs/trajectories.md).
    "windup_pitch_down_deg": (40.0, 55.0),
    "windup_hold_s": (0.1, 0.3),
    "throw_heading_deg": (-15.0, 15.0),
    "throw_elevation_deg": (15.0, 30.0),
    "throw_length_m": (0.22, 0.26),
    # 2-3 m/s at release (paper's tossing), kept off the edges so 200 Hz finite differences read inside the range.
    "release_speed_mps": (2.05, 2.95),
    "gripper_open_s": (0.10, 0.15),
    "follow_through_s": (0.10, 0.14),
    "follow_through_drop_m": (0.05, 0.10),
    # The wrist flicks up toward the throw (15-45 deg from the wind-up), peaking at the release.
    "follow_through_pitch_down_deg": (10.0, 25.0),
    "wrist_snap_s": (0.4, 0.6),
    "wrist_snap_peak_radps": (2.0, MOVE_PEAK_RADPS),
    # The whole throw, wind-up to follow-through end, in x (task frame) within what the arm reaches with the legs
    # planted at the robot's start (ROBOT_BASE_START_M): at full extension the TCP reaches x = 0.41-0.43 m at
    # 0.4-0.5 m high. With the follow-through out to 0.5 m (version 1) every toss needed a step forward, which a
    # controller seeing the release 1 s ahead took during the wind-up and left the wind-up untracked
    # (docs/trajectories.md). The wind-up's pitched-down gripper is within reach from x = -0.10 m (0.40 m ahead of
    # the trunk's centre; -0.25 m in version 2, where the arm folds back on itself); the throw's ranges above fit
    # the 0.45 m left (throw length + the follow-through's v * T / 2, both along the elevation).
    # tests/test_traj_generators.py holds the window to the arm's reach on the MJCF, tests/test_reach.py each
    # event's pose.
    "max_forward_x_m": 0.35,
    "min_windup_x_m": -0.10,
}

# Version 2's toss, where it differs: its wind-up cocked up 0-25 deg and reached back to x = -0.25 m, with a
# longer throw and follow-through.
TOSS_V2 = {
    **{k: v for k, v in TOSS.items() if k != "windup_pitch_down_deg"},
    "object_x_m": (0.0, 0.15),
    "windup_back_m": (0.20, 0.30),
    "windup_down_m": (0.03, 0.10),
    "windup_min_z_m": 0.28,
    "windup_pitch_up_deg": (0.0, 25.0),
    "throw_length_m": (0.25, 0.32),
    "follow_through_s": (0.12, 0.18),
    "follow_through_pitch_down_deg": (20.0, 45.0),
    "min_windup_x_m": -0.25,
}

PICK = {
    **_COMMON,
    "pick_radius_m": (0.10, 0.35),
    "pick_bearing_deg": (-60.0, 60.0),
    "table_z_m": (0.28, 0.38),
    "hover_above_m": (0.08, 0.12),
    "grasp_pitch_down_deg": (60.0, 85.0),
    "grasp_roll_deg": (-15.0, 15.0),
    "yaw_jitter_deg": (-10.0, 10.0),
    "carry_above_table_m": (0.12, 0.22),
    "place_distance_m": (0.15, 0.40),
    "place_max_radius_m": 0.45,
    "place_table_offset_m": (-0.04, 0.04),
    "retreat_up_m": (0.08, 0.15),
    "lift_mean_mps": (0.2, 0.3),
}

PUSH = {
    **_COMMON,
    "contact_radius_m": (0.05, 0.25),
    "contact_bearing_deg": (-45.0, 45.0),
    "table_z_m": (0.28, 0.40),
    "hover_above_m": (0.06, 0.10),
    "push_width_m": (0.0, 0.01),  # fingers closed: the tip pushes
    "push_pitch_down_deg": (45.0, 75.0),
    "push_heading_deg": (-100.0, 100.0),
    "push_length_m": (0.15, 0.35),
    "curved_probability": 0.5,
    "curve_radius_m": (0.3, 0.8),
    "push_speed_mps": (0.05, 0.2),
    "push_ramp_s": (0.3, 0.6),
    "contact_descent_mps": (0.05, 0.1),
    "dwell_s": (0.2, 0.4),
    "lift_off_m": (0.08, 0.12),
    "max_radius_m": 0.5,
}

REORIENT = {
    **_COMMON,
    "work_x_m": (0.05, 0.25),
    "work_y_m": (-0.15, 0.15),
    "work_z_m": (0.40, 0.55),
    "home_pitch_down_deg": (0.0, 30.0),
    "rotations": (2, 4),
    "rotation_deg": (30.0, 90.0),
    "max_from_home_deg": 90.0,
    "rotation_mean_radps": (0.4, 1.2),
    "rotation_min_s": 0.8,
    "position_step_m": 0.03,
    "max_from_work_point_m": 0.06,
    "dwell_s": (0.3, 0.8),
}

# The official ablation generator ("No UMI trajectories", generate_random_trajectories.py): 15 s at 200 Hz from
# (0, 0, 0.4) m, the TCP pointing forward; random position waypoints in the box, each reached in a straight line
# at a constant speed drawn per move; independently random orientations (euler sxyz in the bounds, composed onto the
# forward TCP), each reached at a constant angular speed drawn per move; gripper width 0.
RANDOM = {
    "duration_s": 15.0,
    "start_m": (0.0, 0.0, 0.4),
    "pos_low_m": (-0.5, -0.5, 0.02),
    "pos_high_m": (0.5, 0.5, 0.6),
    "euler_sxyz_low_rad": (-math.pi / 2, -math.pi, -math.pi),
    "euler_sxyz_high_rad": (math.pi / 2, math.pi, math.pi),
    "speed_mps": (0.05, 2.0),
    "angular_speed_radps": (0.1, 3.0),
    "gripper_width_m": 0.0,
}

RANGES: dict[str, dict[str, Any]] = {"toss": TOSS, "pick": PICK, "push": PUSH, "reorient": REORIENT, "random": RANDOM}
# The versions `generate(..., version=N)` makes again, trajectory for trajectory, with their ranges (2: the same
# script with TOSS_V2; only the toss changed in version 3): held-out sets that committed results were evaluated
# on. Version 1's script differed.
RANGES_BY_VERSION: dict[int, dict[str, dict[str, Any]]] = {2: {**RANGES, "toss": TOSS_V2}, GENERATOR_VERSION: RANGES}
GENERATOR_VERSIONS = tuple(RANGES_BY_VERSION)
DEFAULT_COUNT = {"toss": 100, "pick": 100, "push": 100, "reorient": 100, "random": 400}  # random: the official 400
# Bounds every trajectory of a kind stays in (x, y, z), m; tests check them on many seeds.
WORKSPACE_M = {
    "toss": ((TOSS["min_windup_x_m"], TOSS["max_forward_x_m"]), (-0.35, 0.35), (0.25, 0.75)),
    "pick": ((-0.15, 0.50), (-0.50, 0.50), (0.20, 0.65)),
    "push": ((-0.45, 0.55), (-0.55, 0.55), (0.25, 0.55)),
    "reorient": ((-0.05, 0.35), (-0.25, 0.25), (0.30, 0.65)),
    "random": (tuple(zip(RANDOM["pos_low_m"], RANDOM["pos_high_m"], strict=True))),
}


def _u(rng: np.random.Generator, r: tuple[float, float]) -> float:
    return float(rng.uniform(r[0], r[1]))


def _deg(rng: np.random.Generator, r: tuple[float, float]) -> float:
    return math.radians(_u(rng, r))


def _facing_yaw(xy: np.ndarray) -> float:
    """Yaw that points the TCP at a spot as seen from the robot base (the arm reaches out from there)."""
    return math.atan2(float(xy[1]) - ROBOT_BASE_START_M[1], float(xy[0]) - ROBOT_BASE_START_M[0])


def _pose_move(b: MotionBuilder, target_m, quat_wxyz, duration_s: float,
               grip: tuple[float, float] | None = None) -> float:
    """Position and orientation together, both minimum jerk over the same time, from rest to rest; ``grip``
    (width m, duration s) moves the fingers during the move (no longer than it)."""
    b.sync()
    turn_rad = b.rotation_angle_to(quat_wxyz)
    min_s = MIN_JERK_PEAK_OVER_MEAN * turn_rad / MOVE_PEAK_RADPS
    T = b.duration(duration_s) if duration_s > min_s else b.duration(min_s, at_least=True)
    b.move(target_m, T)
    b.rotate(quat_wxyz, T)
    if grip is not None:
        b.grip_to(grip[0], min(grip[1], T))
    return b.sync()


def _reach(b: MotionBuilder, rng, target_m, quat_wxyz, mean_mps: tuple[float, float], min_s: float,
           grip: tuple[float, float] | None = None) -> float:
    dist = float(np.linalg.norm(np.asarray(target_m) - b.position_m))
    return _pose_move(b, target_m, quat_wxyz, max(min_s, dist / _u(rng, mean_mps)), grip)


def _start(rng, R: dict[str, Any], rate_hz: float) -> MotionBuilder:
    q0 = tcp_orientation(_deg(rng, R["start_pitch_down_deg"]))
    b = MotionBuilder(np.array([0.0, 0.0, _u(rng, R["start_z_m"])]), q0, _u(rng, R["open_width_m"]), rate_hz)
    b.wait(_u(rng, R["pause_s"]))
    return b


def _finish(b: MotionBuilder, rng, R: dict[str, Any], start_z_m: float) -> None:
    """Back to a rest pose near the start and a pause: the end of a demonstration."""
    rest = np.array([_u(rng, R["rest_x_m"]), _u(rng, R["rest_y_m"]), start_z_m])
    _reach(b, rng, rest, tcp_orientation(_deg(rng, R["start_pitch_down_deg"])), R["reach_mean_mps"], 0.8)
    b.mark("rest_s")
    b.wait(_u(rng, R["pause_s"]))


def toss(rng: np.random.Generator, rate_hz: float, R: dict[str, Any] = TOSS) -> tuple[MotionBuilder, dict[str, Any]]:
    """Approach, grasp, underhand wind-up (back, the wrist flexed down), accelerating throw to 2-3 m/s, release
    (gripper opens) as the wrist flicks up, follow-through, settle."""
    b = _start(rng, R, rate_hz)
    z0 = float(b.position_m[2])
    w_open = b.width_m
    obj = np.array([_u(rng, R["object_x_m"]), _u(rng, R["object_y_m"]), _u(rng, R["grasp_z_m"])])
    q_grasp = tcp_orientation(_deg(rng, R["grasp_pitch_down_deg"]), _facing_yaw(obj[:2]))
    _reach(b, rng, obj + [0.0, 0.0, _u(rng, R["hover_above_m"])], q_grasp, R["reach_mean_mps"], 0.6)
    _reach(b, rng, obj, q_grasp, R["contact_mean_mps"], 0.4)
    b.mark("grasp_s")
    w_obj = _u(rng, R["object_width_m"])
    b.grip_to(w_obj, _u(rng, R["gripper_close_s"]))
    b.sync()
    lift = obj + [0.0, 0.0, _u(rng, R["lift_m"])]
    _reach(b, rng, lift, q_grasp, R["contact_mean_mps"], 0.4)

    heading = _deg(rng, R["throw_heading_deg"])
    elevation = _deg(rng, R["throw_elevation_deg"])
    u_h = np.array([math.cos(heading), math.sin(heading), 0.0])
    u = np.array([math.cos(elevation) * u_h[0], math.cos(elevation) * u_h[1], math.sin(elevation)])
    v_rel = _u(rng, R["release_speed_mps"])
    # Throw: from rest, speed rising as a smoothstep to v_rel with zero acceleration at release; its length is
    # then v_rel * T / 2 exactly (so T is snapped first and the length follows).
    t_throw = b.duration(2.0 * _u(rng, R["throw_length_m"]) / v_rel)
    throw_len = v_rel * t_throw / 2.0
    # Follow-through: decelerate along the throw (another v * T / 2) while the hand drops.
    t_ft = b.duration(_u(rng, R["follow_through_s"]))
    ft_disp = u * (v_rel * t_ft / 2.0) + np.array([0.0, 0.0, -_u(rng, R["follow_through_drop_m"])])
    windup = lift - _u(rng, R["windup_back_m"]) * u_h - [0.0, 0.0, _u(rng, R["windup_down_m"])]
    windup[2] = max(windup[2], R["windup_min_z_m"])
    # Keep the whole throw within reach: shift the wind-up back if the follow-through would end too far ahead, and
    # not behind min_windup_x_m (the ranges make the longest throw fit between the two).
    forward = (throw_len * u + ft_disp)[0]
    windup[0] = min(max(windup[0], R["min_windup_x_m"]), R["max_forward_x_m"] - forward)
    windup_pitch_down = (_deg(rng, R["windup_pitch_down_deg"]) if "windup_pitch_down_deg" in R
                         else -_deg(rng, R["windup_pitch_up_deg"]))  # version 2
    q_windup = tcp_orientation(windup_pitch_down, heading)
    b.sync()
    turn = b.rotation_angle_to(q_windup)
    # A wind-up that had to move far back (see above) takes longer: no faster than the fastest reach.
    reach_s = float(np.linalg.norm(windup - b.position_m)) / R["reach_mean_mps"][1]
    T_w = max(b.duration(_u(rng, R["windup_s"])),
              b.duration(max(MIN_JERK_PEAK_OVER_MEAN * turn / MOVE_PEAK_RADPS, reach_s), at_least=True))
    b.move(windup, T_w)
    b.rotate(q_windup, T_w)
    t_windup = b.sync()
    b.mark("windup_s")
    # Wrist snap: one minimum-jerk rotation from the wind-up to the follow-through, centred on the release, its
    # peak angular speed bounded; the wind-up pause lasts at least until the snap must begin.
    q_ft = tcp_orientation(_deg(rng, R["follow_through_pitch_down_deg"]), heading)
    snap_angle = float(quat_angle(q_windup, q_ft))
    snap_peak_radps = _u(rng, R["wrist_snap_peak_radps"])
    T_snap = max(b.duration(_u(rng, R["wrist_snap_s"])),
                 b.duration(MIN_JERK_PEAK_OVER_MEAN * snap_angle / snap_peak_radps, at_least=True))
    hold = max(b.duration(_u(rng, R["windup_hold_s"])), b.duration(T_snap / 2.0 - t_throw, at_least=True))
    t_throw0 = b.hold_position_until(t_windup + hold)
    release = windup + throw_len * u
    t_release = b.move(release, t_throw, end_velocity_mps=v_rel * u)
    b.mark("release_s", t_release)
    b.mark("throw_start_s", t_throw0)
    b.move(release + ft_disp, t_ft)
    b.mark("follow_through_end_s", b.pos.end_s)
    # Gripper opens at release.
    b.hold_grip_until(t_release)
    b.grip_to(w_open, _u(rng, R["gripper_open_s"]))
    snap_start = max(t_windup, round((t_release - T_snap / 2.0) * rate_hz) / rate_hz)
    b.hold_orientation_until(snap_start)
    b.rotate(q_ft, T_snap)
    b.sync()
    _finish(b, rng, R, z0)
    params = {
        "release_speed_mps": v_rel,
        "throw_heading_deg": math.degrees(heading),
        "throw_elevation_deg": math.degrees(elevation),
        "throw_length_m": throw_len,
        "throw_duration_s": t_throw,
        "follow_through_s": t_ft,
        "wrist_snap_rad": snap_angle,
        "wrist_snap_s": T_snap,
        "object_m": obj.tolist(),
        "object_width_m": w_obj,
        "release_m": release.tolist(),
    }
    return b, params


def pick(rng: np.random.Generator, rate_hz: float, R: dict[str, Any] = PICK
         ) -> tuple[MotionBuilder, dict[str, Any]]:
    """Reach, descend, close the gripper, lift, carry, place, open, retreat, back to rest."""
    b = _start(rng, R, rate_hz)
    z0 = float(b.position_m[2])
    w_open = b.width_m
    r, bearing = _u(rng, R["pick_radius_m"]), _deg(rng, R["pick_bearing_deg"])
    z_table = _u(rng, R["table_z_m"])
    obj = np.array([r * math.cos(bearing), r * math.sin(bearing), z_table])
    q_grasp = tcp_orientation(_deg(rng, R["grasp_pitch_down_deg"]),
                              _facing_yaw(obj[:2]) + _deg(rng, R["yaw_jitter_deg"]), _deg(rng, R["grasp_roll_deg"]))
    _reach(b, rng, obj + [0.0, 0.0, _u(rng, R["hover_above_m"])], q_grasp, R["reach_mean_mps"], 0.6)
    _reach(b, rng, obj, q_grasp, R["contact_mean_mps"], 0.4)
    b.mark("grasp_s")
    w_obj = _u(rng, R["object_width_m"])
    b.grip_to(w_obj, _u(rng, R["gripper_close_s"]))
    b.sync()
    z_carry = z_table + _u(rng, R["carry_above_table_m"])
    _reach(b, rng, np.array([obj[0], obj[1], z_carry]), q_grasp, R["lift_mean_mps"], 0.5)
    b.mark("lift_s")
    for _ in range(50):  # a place spot within reach; 50 draws always found one in tests
        d, ang = _u(rng, R["place_distance_m"]), float(rng.uniform(-math.pi, math.pi))
        place_xy = obj[:2] + d * np.array([math.cos(ang), math.sin(ang)])
        if np.linalg.norm(place_xy) <= R["place_max_radius_m"] and place_xy[0] >= -0.1:
            break
    else:
        place_xy = obj[:2] * 0.5
    z_place = z_table + _u(rng, R["place_table_offset_m"])
    q_place = tcp_orientation(_deg(rng, R["grasp_pitch_down_deg"]),
                              _facing_yaw(place_xy) + _deg(rng, R["yaw_jitter_deg"]), _deg(rng, R["grasp_roll_deg"]))
    _reach(b, rng, np.array([*place_xy, z_carry]), q_place, R["reach_mean_mps"], 0.8)
    _reach(b, rng, np.array([*place_xy, z_place]), q_place, R["contact_mean_mps"], 0.4)
    b.mark("place_s")
    b.grip_to(w_open, _u(rng, R["gripper_close_s"]))
    b.sync()
    b.mark("open_end_s")
    _reach(b, rng, np.array([*place_xy, z_place + _u(rng, R["retreat_up_m"])]), q_place, R["lift_mean_mps"], 0.4)
    _finish(b, rng, R, z0)
    params = {"object_m": obj.tolist(), "place_m": [float(place_xy[0]), float(place_xy[1]), z_place],
              "carry_z_m": z_carry, "object_width_m": w_obj}
    return b, params


def push(rng: np.random.Generator, rate_hz: float, R: dict[str, Any] = PUSH
         ) -> tuple[MotionBuilder, dict[str, Any]]:
    """Approach with closed fingers, touch down gently, push slowly (0.05-0.2 m/s) along a line or an arc on the
    table plane, dwell, lift off, back to rest."""
    b = _start(rng, R, rate_hz)
    z0 = float(b.position_m[2])
    w_open = b.width_m
    z_table = _u(rng, R["table_z_m"])
    for _ in range(100):  # a push that stays within reach; the last draw is taken if none does
        r, bearing = _u(rng, R["contact_radius_m"]), _deg(rng, R["contact_bearing_deg"])
        contact = np.array([r * math.cos(bearing), r * math.sin(bearing), z_table])
        heading = _deg(rng, R["push_heading_deg"])
        length = _u(rng, R["push_length_m"])
        curved = bool(rng.uniform() < R["curved_probability"])
        curvature = (1.0 / _u(rng, R["curve_radius_m"])) * (1.0 if rng.uniform() < 0.5 else -1.0) if curved else 0.0
        s = np.linspace(0.0, length, 9)
        if abs(curvature) < 1e-12:
            path = contact[:2] + s[:, None] * [math.cos(heading), math.sin(heading)]
        else:
            path = contact[:2] + np.stack(((np.sin(heading + curvature * s) - math.sin(heading)) / curvature,
                                           (math.cos(heading) - np.cos(heading + curvature * s)) / curvature), axis=1)
        if np.linalg.norm(path, axis=1).max() <= R["max_radius_m"]:
            break
    speed = _u(rng, R["push_speed_mps"])
    pitch = _deg(rng, R["push_pitch_down_deg"])
    q_push = tcp_orientation(pitch, heading)
    close = (_u(rng, R["push_width_m"]), _u(rng, R["gripper_close_s"]))  # fingers close on the way
    _reach(b, rng, contact + [0.0, 0.0, _u(rng, R["hover_above_m"])], q_push, R["reach_mean_mps"], 0.6, close)
    _reach(b, rng, contact, q_push, R["contact_descent_mps"], 0.5)
    b.mark("contact_s")
    b.wait(_u(rng, R["dwell_s"]))
    t0 = b.mark("push_start_s")
    # Ramp up to the push speed, cruise, ramp down (smoothstep speed ramps: no overshoot above the speed).
    t_ramp = b.duration(_u(rng, R["push_ramp_s"]))
    ramp_len = speed * t_ramp / 2.0
    t_cruise = b.duration(max(length - 2.0 * ramp_len, 0.0) / speed)
    piece = b.planar_path(heading, curvature, ramp_len, t_ramp, 0.0, speed)
    piece = b.planar_path(piece.end_heading_rad, curvature, speed * t_cruise, t_cruise, speed, speed)
    piece = b.planar_path(piece.end_heading_rad, curvature, ramp_len, t_ramp, speed, 0.0)
    t1 = b.pos.end_s
    # The tool turns with the path (yaw follows the tangent), minimum jerk over the push.
    b.rotate(tcp_orientation(pitch, piece.end_heading_rad), t1 - t0)
    b.sync()
    b.mark("push_end_s")
    b.mark("cruise_start_s", t0 + t_ramp)
    b.mark("cruise_end_s", t1 - t_ramp)
    b.wait(_u(rng, R["dwell_s"]))
    _reach(b, rng, b.position_m + [0.0, 0.0, _u(rng, R["lift_off_m"])], b.orientation_wxyz,
           R["contact_mean_mps"], 0.4)
    b.grip_to(w_open, _u(rng, R["gripper_close_s"]))
    _finish(b, rng, R, z0)
    params = {"push_speed_mps": speed, "push_length_m": 2 * ramp_len + speed * t_cruise,
              "curvature_per_m": curvature, "push_heading_deg": math.degrees(heading), "contact_m": contact.tolist()}
    return b, params


def reorient(rng: np.random.Generator, rate_hz: float, R: dict[str, Any] = REORIENT
             ) -> tuple[MotionBuilder, dict[str, Any]]:
    """Hold an object, bring it to a work point, then several precise wrist rotations (30-90 deg about tool
    axes or random axes, never more than 90 deg from the home orientation) with small position changes and pauses."""
    b = _start(rng, R, rate_hz)
    z0 = float(b.position_m[2])
    w_open = b.width_m
    b.mark("grasp_s")
    b.grip_to(_u(rng, R["object_width_m"]), _u(rng, R["gripper_close_s"]))
    b.sync()
    work = np.array([_u(rng, R["work_x_m"]), _u(rng, R["work_y_m"]), _u(rng, R["work_z_m"])])
    q_home = tcp_orientation(_deg(rng, R["home_pitch_down_deg"]), _facing_yaw(work[:2]))
    _reach(b, rng, work, q_home, (0.2, 0.4), 0.8)
    b.mark("rotations_start_s")
    rotations = []
    max_home = math.radians(R["max_from_home_deg"])
    for _ in range(int(rng.integers(R["rotations"][0], R["rotations"][1] + 1))):
        q_cur = b.orientation_wxyz
        target = q_home
        axis_name = "home"
        for _try in range(20):
            choice = int(rng.integers(0, 4))
            axis = np.eye(3)[choice] if choice < 3 else rng.normal(size=3)
            angle = _deg(rng, R["rotation_deg"]) * (1.0 if rng.uniform() < 0.5 else -1.0)
            cand = quat_mul(q_cur, quat_from_axis_angle(axis, angle))  # about the TCP's own axes
            if float(quat_angle(q_home, cand)) <= max_home:
                target, axis_name = cand, ("tcp_x", "tcp_y", "tcp_z", "random")[choice]
                break
        angle_rad = float(quat_angle(q_cur, target))
        step = rng.normal(size=3)
        step *= R["position_step_m"] * float(rng.uniform()) / np.linalg.norm(step)
        p = b.position_m + step
        off = p - work
        if np.linalg.norm(off) > R["max_from_work_point_m"]:
            p = work + off * (R["max_from_work_point_m"] / np.linalg.norm(off))
        T = max(R["rotation_min_s"], angle_rad / _u(rng, R["rotation_mean_radps"]))
        _pose_move(b, p, target, T)
        rotations.append({"axis": axis_name, "angle_deg": math.degrees(angle_rad), "duration_s": b.duration(T)})
        b.wait(_u(rng, R["dwell_s"]))
    back = float(quat_angle(b.orientation_wxyz, q_home))
    _pose_move(b, work, q_home, max(R["rotation_min_s"], back / _u(rng, R["rotation_mean_radps"])))
    b.mark("rotations_end_s")
    b.grip_to(w_open, _u(rng, R["gripper_close_s"]))
    b.sync()
    _finish(b, rng, R, z0)
    return b, {"work_point_m": work.tolist(), "rotations": rotations}


def random_walk(rng: np.random.Generator, rate_hz: float, duration_s: float | None = None
                ) -> tuple[MotionBuilder, dict[str, Any]]:
    """The official ablation's random trajectories (see RANDOM): constant-speed straight moves between random
    waypoints and constant-angular-speed slerps between random orientations, on independent clocks."""
    R = RANDOM
    duration = float(duration_s or R["duration_s"])
    b = MotionBuilder(np.array(R["start_m"]), Q_TCP_FORWARD, R["gripper_width_m"], rate_hz, snap_to_grid=False)
    lo, hi = np.array(R["pos_low_m"]), np.array(R["pos_high_m"])
    while b.pos.end_s < duration:
        target = rng.uniform(lo, hi)
        dist = float(np.linalg.norm(target - b.position_m))
        move_s = dist / _u(rng, R["speed_mps"])
        if move_s > 1e-9:
            b.line(target, move_s)
    elo, ehi = np.array(R["euler_sxyz_low_rad"]), np.array(R["euler_sxyz_high_rad"])
    while b.orn.end_s < duration:
        q = quat_mul(Q_TCP_FORWARD, quat_from_euler_sxyz(*rng.uniform(elo, ehi)))
        rot_s = b.rotation_angle_to(q) / _u(rng, R["angular_speed_radps"])
        if rot_s > 1e-9:
            b.rotate(q, rot_s, linear=True)
    b.hold_grip_until(duration)
    return b, {"duration_s": duration}


KINDS: dict[str, Callable[..., tuple[MotionBuilder, dict[str, Any]]]] = {
    "toss": toss, "pick": pick, "push": push, "reorient": reorient, "random": random_walk,
}


def generate(
    kind: str,
    count: int | None = None,
    seed: int = 0,
    rate_hz: float = DEFAULT_RATE_HZ,
    duration_s: float | None = None,
    progress: Callable[[int, int], None] | None = None,
    version: int = GENERATOR_VERSION,
) -> TrajectorySet:
    """``count`` trajectories of ``kind``. ``duration_s``: random, the walk's length (default 15 s); the other
    kinds, every trajectory this long (shorter motions hold their last pose as the official loader pads, longer
    ones are cut). ``version``: an earlier generator version's trajectories (GENERATOR_VERSIONS)."""
    if kind not in KINDS:
        raise ValueError(f"unknown trajectory kind {kind!r}: use one of {', '.join(KINDS)}")
    if version not in GENERATOR_VERSIONS:
        raise ValueError(f"generator version {version} cannot be made again: this umi_traj makes versions "
                         f"{', '.join(map(str, GENERATOR_VERSIONS))}")
    ranges = RANGES_BY_VERSION[version][kind]
    count = DEFAULT_COUNT[kind] if count is None else int(count)
    if count < 1:
        raise ValueError(f"count must be at least 1, got {count}")
    if duration_s is not None and not duration_s > 0:
        raise ValueError(f"duration must be positive, got {duration_s} s")
    trajectories, infos = [], []
    # One child seed per trajectory: trajectory k does not depend on how many are generated.
    for k, child in enumerate(np.random.SeedSequence(seed).spawn(count)):
        rng = np.random.default_rng(child)
        if kind == "random":
            b, params = random_walk(rng, rate_hz, duration_s)
            t, pos, quat, width = b.sample(params["duration_s"])
        else:
            b, params = KINDS[kind](rng, rate_hz, ranges)
            t, pos, quat, width = b.sample(duration_s)
        trajectories.append((t, pos, quat, width))
        infos.append({"kind": kind, "events_s": b.events_s, "params": params})
        if progress is not None:
            progress(k + 1, count)
    meta = default_meta(
        kind,
        f"umi traj generate --kind {kind} --count {count} --seed {seed}"
        + (f" --generator-version {version}" if version != GENERATOR_VERSION else ""),
        rate_hz,
        generator={"name": f"umi_traj.generators.{KINDS[kind].__name__}", "version": version,
                   "ranges": _jsonable(ranges), "duration_s": duration_s},
        seed=int(seed),
        trajectories=infos,
    )
    return TrajectorySet.from_trajectories(trajectories, meta)


def _jsonable(d: dict[str, Any]) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}
