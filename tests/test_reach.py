"""The arm-reach check (umi_robots.reach): it finds poses the arm can reach, reports those it cannot, and the
toss generator's event poses are within the arm's reach from the standing start."""

from __future__ import annotations

import numpy as np

from umi_robots import load_spec
from umi_robots.go2_arx5.spec import ARM_JOINTS
from umi_robots.reach import ArmReach
from umi_traj.generators import generate
from umi_traj.trajset import ROBOT_BASE_START_M


def test_the_solver_reaches_poses_made_from_arm_configurations_and_not_one_out_of_reach():
    arm = ArmReach(load_spec(), ARM_JOINTS, ROBOT_BASE_START_M)
    rng = np.random.default_rng(3)
    for _ in range(10):
        r = arm.solve(*arm.random_reachable_pose(rng))
        assert r.reached and r.pos_err_m < 1e-3 and r.orn_err_rad < 1e-2, (r.pos_err_m, r.orn_err_rad)
        assert np.all(r.q_rad >= arm.lo) and np.all(r.q_rad <= arm.hi)
    far = arm.solve(np.asarray(ROBOT_BASE_START_M) + [2.0, 0.0, 0.0], (1.0, 0.0, 0.0, 0.0))
    assert not far.reached and far.pos_err_m > 1.0


def test_every_event_pose_of_the_toss_lies_within_the_arms_reach():
    """Grasp, wind-up, throw start, release, follow-through end and rest: the arm reaches each from the standing
    start. Version 2's wind-up, a forward-pointing gripper cocked up near the trunk, did not (1 in 100;
    docs/trajectories.md, "Poses within reach"; tools/reach_check.py)."""
    arm = ArmReach(load_spec(), ARM_JOINTS, ROBOT_BASE_START_M)
    tosses = generate("toss", count=8, seed=1)
    for k in range(len(tosses)):
        events = tosses.info(k)["events_s"]
        assert {"grasp_s", "windup_s", "throw_start_s", "release_s", "follow_through_end_s", "rest_s"} <= set(events)
        for event, t_s in events.items():
            s = tosses.sample(k, t_s)
            r = arm.solve(np.asarray(s.pos_m).reshape(3), np.asarray(s.quat_wxyz).reshape(4))
            assert r.reached, (k, event, r.pos_err_m, np.degrees(r.orn_err_rad))
