"""The WBC service in its own process against the simulator and odometry (real processes, real Zenoh).

The controller here is a real exported controller (metadata + TorchScript) whose network outputs zeros: it holds
the default pose, so these tests exercise the service's modes, safety checks and bad-input handling without
depending on a trained network (tracking quality is issue 5's sim-in-the-loop test with the trained one).
"""

from __future__ import annotations

import sys
import time

import numpy as np
import pytest
from helpers import wait_for

from umi_core import msgs
from umi_robots import load_spec
from umi_traj.rotations import quat_angle
from umi_traj.trajset import TrajectorySet, default_meta
from umi_wbc.simloop import stall_process
from umi_wbc.stack import WbcStack, zero_controller

SPEC = load_spec()
STAND = 2.0  # WbcService's MODES.index("STAND")
TRACK = 3.0
HOLD = 4.0


def line_set(path, seconds: float = 2.0) -> None:
    """One trajectory: 5 cm up in `seconds`, level gripper, at 200 Hz."""
    t = np.arange(0.0, seconds + 1e-9, 0.005)
    pos = np.stack((np.zeros_like(t), np.zeros_like(t), 0.05 * t / seconds), axis=-1)
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (len(t), 1))
    TrajectorySet.from_trajectories([(t, pos, quat, np.full(len(t), 0.04))], default_meta("line", "test")).save(path)


@pytest.fixture
def stack(request, tmp_path):
    """sim + odom + wbc (+ the replay policy if the test is marked with_policy; more WBC params with wbc_params)."""
    zero_controller(tmp_path / "ctrl", SPEC)
    policy = None
    if request.node.get_closest_marker("with_policy"):
        line_set(tmp_path / "line.npz")
        policy = {"trajectories": str(tmp_path / "line.npz"), "start_after_s": 2.0}
    extra = request.node.get_closest_marker("wbc_params")
    s = WbcStack(tmp_path, {"controller": str(tmp_path / "ctrl"), "stand_up_s": 0.5, **(extra.kwargs if extra else {})},
                 policy)
    with s:
        yield s.bus, s.statuses["wbc"], list(s.procs.values())
    for log in s.logs.values():
        sys.stderr.write(log)  # pytest shows the children's logs for a failed test


def latest_metrics(statuses):
    return statuses[-1].metrics if statuses and statuses[-1].state == msgs.ServiceStatus.STATE_RUNNING else {}


def trajectory_at(ee: msgs.EEState, offset_m=(0.0, 0.0, 0.0), seconds: float = 1.5, generation: int = 1):
    tr = msgs.EETrajectory(policy_id="test", generation=generation)
    t0 = time.time_ns()
    for k in range(int(seconds * 10) + 1):
        w = tr.waypoints.add(time_ns=t0 + k * 100_000_000, gripper_width_m=0.04)
        w.tcp_in_task.CopyFrom(ee.tcp_in_task)
        w.tcp_in_task.position_m.x += offset_m[0]
        w.tcp_in_task.position_m.y += offset_m[1]
        w.tcp_in_task.position_m.z += offset_m[2]
    return tr


def test_stand_refuse_track_and_survive_garbage(stack):
    bus, statuses, procs = stack
    commands: list[msgs.JointCommand] = []
    ees: list[msgs.EEState] = []
    bus.subscriber("joints/command", commands.append)
    bus.subscriber("ee/state", ees.append)
    wait_for(lambda: latest_metrics(statuses).get("mode") == STAND, 90.0, interval_s=0.2, what="wbc standing")
    wait_for(lambda: ees, 5.0, what="ee/state")
    # Standing up, the gripper stays where it was (the sim starts it open): the WBC does not move it unasked.
    assert commands and np.allclose([c.gripper_width_m for c in commands], SPEC.gripper_width_range_m[1])
    pub = bus.publisher("ee/trajectory")

    pub.publish(trajectory_at(ees[-1], offset_m=(0.8, 0.0, 0.0)))  # 0.8 m away: refused, the robot holds
    wait_for(lambda: latest_metrics(statuses).get("rejected_trajectories", 0) >= 1, 10.0, what="a refusal")
    assert latest_metrics(statuses)["mode"] == STAND

    bus.session.put(pub.key, b"\xff\x00garbage", encoding=pub.stream.encoding)  # undecodable: dropped, counted
    pub.publish(trajectory_at(ees[-1], seconds=1.5, generation=2))  # at the TCP: tracking starts
    wait_for(lambda: latest_metrics(statuses).get("mode") == TRACK, 10.0, interval_s=0.1, what="tracking")
    wait_for(lambda: latest_metrics(statuses).get("mode") == HOLD, 10.0, interval_s=0.1,
             what="holding the last target after the trajectory's end")
    pub.publish(trajectory_at(ees[-1], seconds=1.5, generation=3))  # a new one takes over from HOLD
    wait_for(lambda: latest_metrics(statuses).get("mode") == TRACK, 10.0, interval_s=0.1, what="tracking again")
    assert all(p.poll() is None for p in procs)
    rng = np.asarray(SPEC.joint_range_rad)
    for c in commands:
        q = np.asarray(c.position_rad)
        assert np.isfinite(q).all() and (q >= rng[:, 0] - 1e-9).all() and (q <= rng[:, 1] + 1e-9).all()
    assert {c.mode for c in commands} >= {msgs.JointCommand.MODE_POSITION}


def test_a_standing_robot_is_not_stood_up_again(stack):
    _, statuses, _ = stack
    wait_for(lambda: latest_metrics(statuses).get("mode") == STAND, 90.0, interval_s=0.2, what="standing")
    events = [st.last_event for st in statuses if st.last_event]
    # The simulator's robot starts standing (settled under the default pose's PD): straight to STAND.
    assert any(e.startswith("DAMP -> STAND: joint states arrived: standing already") for e in events), events
    assert not any("STAND_UP" in e for e in events), events


@pytest.mark.wbc_params(standing_within_rad=0.0)
def test_a_robot_off_its_default_pose_is_stood_up(stack):
    _, statuses, _ = stack
    wait_for(lambda: latest_metrics(statuses).get("mode") == STAND, 90.0, interval_s=0.2, what="standing")
    events = [st.last_event for st in statuses if st.last_event]
    assert any(e.startswith("DAMP -> STAND_UP: joint states arrived") for e in events), events
    assert any(e.startswith("STAND_UP -> STAND: stood up") for e in events), events


def test_stale_odometry_stops_tracking_and_stale_joint_states_damp(stack):
    bus, statuses, procs = stack
    sim, odom, wbc = procs
    ees: list[msgs.EEState] = []
    commands: list[msgs.JointCommand] = []
    bus.subscriber("ee/state", ees.append)
    bus.subscriber("joints/command", commands.append)
    wait_for(lambda: latest_metrics(statuses).get("mode") == STAND and ees, 90.0, interval_s=0.2, what="standing")
    bus.publisher("ee/trajectory").publish(trajectory_at(ees[-1], seconds=20.0))
    wait_for(lambda: latest_metrics(statuses).get("mode") == TRACK, 10.0, interval_s=0.1, what="tracking")
    odom.terminate()  # the odometry stops: after odom_timeout_s the robot holds and stands
    wait_for(lambda: latest_metrics(statuses).get("mode") == STAND, 10.0, interval_s=0.1, what="standing")
    assert latest_metrics(statuses)["stale_odom"] >= 1
    sim.terminate()  # joint states stop too: after damp_after_s, damping
    wait_for(lambda: latest_metrics(statuses).get("mode") == 0.0, 10.0, interval_s=0.1, what="damping")
    assert commands[-1].mode == msgs.JointCommand.MODE_DAMPING and wbc.poll() is None
    # Standing and damping after tracking keep the trajectory's gripper width: what it carried is not dropped.
    widths = np.array([c.gripper_width_m for c in commands])
    tracked = np.flatnonzero(np.isclose(widths, 0.04))
    assert len(tracked) and np.allclose(widths[tracked[0]:], 0.04)


@pytest.mark.wbc_params(damp_after_s=5.0, resume_within_s=0.5)
def test_after_a_short_stall_the_controller_takes_over_again_after_a_long_one_the_robot_stands(stack):
    """The simulator's process stopped mid-tracking (SIGSTOP: what a starved or preempted process looks like to
    the WBC): joint states go stale, the robot stands on its last joint targets. Back within resume_within_s
    (0.5 s here; off by default), the controller balances again, holding the TCP where it is; back later, the
    robot stands until a new trajectory comes (damp_after_s raised so that the long stall does not damp)."""
    bus, statuses, procs = stack
    sim = procs[0]
    ees: list[msgs.EEState] = []
    bus.subscriber("ee/state", ees.append)
    pub = bus.publisher("ee/trajectory")

    def events() -> list[str]:
        return [st.last_event for st in statuses]

    wait_for(lambda: latest_metrics(statuses).get("mode") == STAND and ees, 90.0, interval_s=0.2, what="standing")
    pub.publish(trajectory_at(ees[-1], seconds=30.0))
    wait_for(lambda: latest_metrics(statuses).get("mode") == TRACK, 10.0, interval_s=0.1, what="tracking")
    stall_process(sim.pid, 0.15)
    wait_for(lambda: latest_metrics(statuses).get("mode") == HOLD, 10.0, interval_s=0.1,
             what="the controller holding after the short stall")
    assert any(e.startswith("TRACK -> STAND: stale joint states") for e in events()), events()
    assert any(e.startswith("STAND -> HOLD: inputs fresh again after") for e in events()), events()
    pub.publish(trajectory_at(ees[-1], seconds=30.0, generation=2))
    wait_for(lambda: latest_metrics(statuses).get("mode") == TRACK, 10.0, interval_s=0.1, what="tracking again")
    resumed = sum(e.startswith("STAND -> HOLD") for e in events())
    stall_process(sim.pid, 1.2)
    wait_for(lambda: latest_metrics(statuses).get("mode") == STAND and ees, 10.0, interval_s=0.1,
             what="standing after the long stall")
    n = len(ees)
    wait_for(lambda: len(ees) > n + 50, 10.0, interval_s=0.1, what="fresh states after the long stall")
    assert latest_metrics(statuses)["mode"] == STAND
    assert sum(e.startswith("STAND -> HOLD") for e in events()) == resumed, events()
    assert all(p.poll() is None for p in procs)


@pytest.mark.with_policy
def test_replay_policy_drives_the_wbc_from_the_current_tcp(stack):
    bus, statuses, procs = stack
    chunks: list[msgs.EETrajectory] = []
    ees: list[msgs.EEState] = []
    bus.subscriber("ee/trajectory", chunks.append)
    bus.subscriber("ee/state", ees.append)
    policy_status: list[msgs.ServiceStatus] = []
    bus.subscriber("svc/status", policy_status.append, name="policy")
    wait_for(lambda: latest_metrics(statuses).get("mode") == TRACK, 90.0, interval_s=0.1, what="tracking")
    ee_at_start = ees[-1].tcp_in_task.position_m
    first = chunks[0].waypoints[0].tcp_in_task.position_m
    # The trajectory was placed on the TCP: its first target is where the TCP was (within the robot's sway).
    assert abs(first.x - ee_at_start.x) < 0.02 and abs(first.z - ee_at_start.z) < 0.02
    q_first, q_ee = (np.array([o.w, o.x, o.y, o.z]) for o in (chunks[0].waypoints[0].tcp_in_task.orientation,
                                                              ees[-1].tcp_in_task.orientation))
    assert quat_angle(q_first, q_ee) < 0.05
    wait_for(lambda: latest_metrics(policy_status).get("done") == 1.0, 10.0, interval_s=0.1, what="replay done")
    wait_for(lambda: latest_metrics(statuses).get("mode") == HOLD, 5.0, interval_s=0.1, what="holding")
    gens = [c.generation for c in chunks]
    assert gens == sorted(gens) and len(gens) >= 15  # 10 Hz for 2 s
    last = chunks[-1].waypoints[-1].tcp_in_task.position_m
    assert last.z - first.z == pytest.approx(0.05, abs=1e-3)  # the whole 5 cm rise, relative to the start
    times = [w.time_ns for c in chunks for w in c.waypoints]
    assert all(np.diff([w.time_ns for w in c.waypoints]).min() > 0 for c in chunks) and times


def test_stack_bench_measures_the_control_path_of_both_schedules():
    from umi_wbc.bench import run_wbc_stack_bench

    r = run_wbc_stack_bench(2.0)
    for name in ("timesharing", "realtime"):
        st = r[name]
        assert 0 < st["control_path_p50_ms"] <= st["control_path_p99_ms"] and st["jitter_p99_ms"] > 0, st
        assert not st["fell"]
    assert r["control_path_p99_ms"] == r[r["composed"]]["control_path_p99_ms"]


def test_stack_bench_keeps_the_compose_files_cpu_affinities_in_both_schedules():
    from umi_wbc.bench import _sched_variant, realtime_priorities

    prio = realtime_priorities()

    for realtime in (False, True):
        doc = {"services": {"wbc": {"sched": {"cpus": [1], "realtime_priority": 10}}, "odom": {"sched": {"cpus": [0]}},
                            "sim": {}, "recorder": {"sched": {"realtime_priority": 5}}}}
        _sched_variant(realtime)(doc)
        s = doc["services"]
        for name, cpus in (("wbc", [1]), ("odom", [0])):
            want = {"cpus": cpus, "realtime_priority": prio[name]} if realtime else {"cpus": cpus}
            assert s[name]["sched"] == want, (name, s[name])
        assert "sched" not in s["recorder"]
        assert s["sim"].get("sched") == ({"realtime_priority": prio["sim"]} if realtime else None)
