"""Where the simulated robot stands before it tracks, from a sim-in-the-loop MCAP (umi demo, the loop tests).

    .venv/bin/python tools/stance.py RECORDING.mcap [--every-s 0.5] [--until-s 10]
    .venv/bin/python tools/stance.py --from-keyframe [--every-s 0.5] [--until-s 20]

Prints one JSON line per --every-s of sim truth (time from the recording's start, base height, TCP in the world)
and one at each of the WBC's mode changes, up to --until-s: how the stance moves while the robot stands
(docs/sim.md, "Start-up"). --from-keyframe: the same for the MuJoCo backend from the home keyframe under the
default pose's PD, no command (what `Backend.settle` runs), and the wall time of `settle()`.
"""

from __future__ import annotations

import argparse
import json
import time

from umi_core.record import read_messages


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("recording", nargs="?")
    p.add_argument("--from-keyframe", action="store_true", help="the backend standing from its home keyframe")
    p.add_argument("--every-s", type=float, default=0.5)
    p.add_argument("--until-s", type=float, default=10.0)
    args = p.parse_args()
    if args.from_keyframe:
        return from_keyframe(args.every_s, args.until_s)
    if args.recording is None:
        p.error("give a recording (.mcap) or --from-keyframe")
    t0_ns, last, next_s, event = None, None, 0.0, None
    for m in read_messages(args.recording):
        t0_ns = t0_ns or m.log_time_ns
        t_s = (m.log_time_ns - t0_ns) * 1e-9
        if t_s > args.until_s:
            break
        if m.topic.endswith("/sim/truth"):
            tcp = m.message.tcp_in_world.position_m
            last = {"t_s": round(t_s, 3), "base_z_m": round(m.message.base_in_world.position_m.z, 4),
                    "tcp_m": [round(tcp.x, 4), round(tcp.y, 4), round(tcp.z, 4)]}
            if t_s >= next_s:
                print(json.dumps(last))
                next_s += args.every_s
        elif m.topic.endswith("/svc/wbc/status") and m.message.last_event and m.message.last_event != event:
            event = m.message.last_event
            print(json.dumps({"wbc": event, "at": last}))


def from_keyframe(every_s: float, until_s: float) -> None:
    from umi_sim.backend import make_backend
    from umi_sim.model import RobotModel

    robot = RobotModel()
    sim = make_backend("mujoco", robot)
    for k in range(1, int(round(until_s / every_s)) + 1):
        sim.step(round(every_s / sim.dt_s))
        st = sim.state()
        print(json.dumps({"t_s": round(k * every_s, 3), "base_z_m": round(float(st.base_pos_m[2]), 4),
                          "tcp_m": [round(float(v), 4) for v in st.tcp_pos_m]}))
    t0 = time.perf_counter()
    make_backend("mujoco", robot).settle()
    print(json.dumps({"settle_wall_s": round(time.perf_counter() - t0, 3)}))


if __name__ == "__main__":
    main()
