"""The arm-reach check (umi_robots.reach): it finds poses the arm can reach, reports those it cannot, and the
toss generator's grasp and rest poses are within the arm's reach from the standing start."""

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


def test_the_tosss_grasp_and_rest_lie_within_the_arms_reach():
    """Its wind-up, a forward-pointing gripper cocked back near the trunk, does not (docs/trajectories.md,
    "Poses within reach"; tools/reach_check.py): that needs the whole body."""
    arm = ArmReach(load_spec(), ARM_JOINTS, ROBOT_BASE_START_M)
    tosses = generate("toss", count=8, seed=1)
    for k in range(len(tosses)):
        for event in ("grasp_s", "rest_s"):
            s = tosses.sample(k, tosses.info(k)["events_s"][event])
            r = arm.solve(np.asarray(s.pos_m).reshape(3), np.asarray(s.quat_wxyz).reshape(4))
            assert r.reached, (k, event, r.pos_err_m, np.degrees(r.orn_err_rad))
