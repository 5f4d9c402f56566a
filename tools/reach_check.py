"""Which of a generated set's event poses the arm alone reaches, the trunk level at the robot's start.

    .venv/bin/python tools/reach_check.py [--kind toss] [--count 30] [--seed 1] [--json]

For every trajectory of `umi traj generate --kind K --count N --seed S` and each of its named events (a toss:
grasp, windup, throw_start, release, follow_through_end, rest), the closest the arm gets to the target pose
(umi_robots.reach: inverse kinematics on the MJCF, trunk at umi_traj's ROBOT_BASE_START_M). Prints, per event,
the median and worst position and orientation error and how many poses are reached (< 1 cm and < 3 deg), after
a first row of poses made by forward kinematics from random arm configurations, which are reachable by
construction: what the solver finds there is how far its answers can be trusted (docs/trajectories.md).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from umi_robots import load_spec
from umi_robots.go2_arx5.spec import ARM_JOINTS
from umi_robots.reach import ArmReach
from umi_traj.generators import KINDS, generate
from umi_traj.trajset import ROBOT_BASE_START_M


def summary(errors: list[tuple[float, float, bool]]) -> dict:
    pos_cm = np.array([e[0] for e in errors]) * 100.0
    orn_deg = np.degrees([e[1] for e in errors])
    return {"poses": len(errors), "reached": int(sum(e[2] for e in errors)),
            "pos_err_cm_median": float(np.median(pos_cm)), "pos_err_cm_max": float(pos_cm.max()),
            "orn_err_deg_median": float(np.median(orn_deg)), "orn_err_deg_max": float(orn_deg.max())}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--kind", default="toss", choices=[k for k in KINDS if k != "random"])
    p.add_argument("--count", type=int, default=30)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    arm = ArmReach(load_spec(), ARM_JOINTS, ROBOT_BASE_START_M)
    rng = np.random.default_rng(args.seed)
    rows: dict[str, dict] = {}
    checks = []
    for _ in range(args.count):
        r = arm.solve(*arm.random_reachable_pose(rng))
        checks.append((r.pos_err_m, r.orn_err_rad, r.reached))
    rows["(forward-kinematics poses)"] = summary(checks)
    trajectories = generate(args.kind, count=args.count, seed=args.seed)
    by_event: dict[str, list] = {}
    for k in range(len(trajectories)):
        for event, t_s in sorted(trajectories.info(k).get("events_s", {}).items(), key=lambda kv: kv[1]):
            s = trajectories.sample(k, t_s)
            r = arm.solve(np.asarray(s.pos_m).reshape(3), np.asarray(s.quat_wxyz).reshape(4))
            by_event.setdefault(event.removesuffix("_s"), []).append((r.pos_err_m, r.orn_err_rad, r.reached))
    rows.update({event: summary(errors) for event, errors in by_event.items()})
    if args.json:
        print(json.dumps({"kind": args.kind, "count": args.count, "seed": args.seed, "events": rows}))
        return
    print(f"{'event':28s} reached   position cm (median / max)   orientation deg (median / max)")
    for event, r in rows.items():
        print(f"{event:28s} {r['reached']:3d}/{r['poses']:<3d}   {r['pos_err_cm_median']:6.2f} / "
              f"{r['pos_err_cm_max']:6.2f}              {r['orn_err_deg_median']:6.1f} / {r['orn_err_deg_max']:6.1f}")


if __name__ == "__main__":
    main()
