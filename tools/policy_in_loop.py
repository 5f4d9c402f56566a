"""A trained diffusion policy in the loop: compose/sim.yaml with a PolicyServer on CHECKPOINT that the WBC follows.

    .venv/bin/python tools/policy_in_loop.py CHECKPOINT [--out DIR] [--swap-after-s S] [--seconds 20] [--demos D]
                                              [--inference-steps N] [--prop-episode K]

The replayed toss of compose/sim.yaml (policy id "a") still runs: it ends the episode (sim-in-the-loop episodes
end when the policy service is done) and, with --swap-after-s, the WBC follows it first and is handed to the
diffusion server ("d") that many seconds into tracking (`umi policy use d`), so the server starts from a
replayed, open-gripper pose instead of stand-up's. Prints one JSON line: tracking error against the followed
targets, fell, the chunks the WBC accepted and refused, and what the TCP did (path length, 99.5th-percentile
speed, gripper range), from the episode's MCAP. --prop-episode K (with --demos) puts the toss's object in the
scene where that demonstration had it (the simulator's params.prop, umi_sim.prop; the dataset's attrs
umi_on_legs.props) and adds what became of it: the simulator's prop events (grasped, released at a speed, landed).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from umi_core.record import read_messages
from umi_wbc.simloop import isolated_copy, run_episode

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--out", type=Path, default=Path(".umi/policy-in-loop"))
    p.add_argument("--swap-after-s", type=float, help="follow the replayed toss first, then d from this time")
    p.add_argument("--seconds", type=float, default=20.0, help="seconds of tracking")
    p.add_argument("--demos", type=Path, help="a dataset.zarr.zip: the same motion figures for its demonstrations")
    p.add_argument("--inference-steps", type=int, help="the server's DDIM steps (default: the checkpoint's)")
    p.add_argument("--prop-episode", type=int, help="with --demos: the object where this demonstration had it")
    args = p.parse_args()
    if not args.checkpoint.is_file():
        sys.exit(f"{args.checkpoint}: no such checkpoint (give a latest.ckpt that `umi policy train` wrote)")
    prop = demo_prop(args.demos, args.prop_episode) if args.prop_episode is not None else None
    os.environ.setdefault("UMI_STATE_DIR", str(args.out / "state"))
    first = "a" if args.swap_after_s is not None else "d"

    def edit(doc: dict) -> None:
        doc["services"]["policy"]["params"]["policy_id"] = "a"
        doc["services"]["d"] = {"host": "local", "run": "umi_policy.server:PolicyServer", "restart": "no",
                                "params": {"checkpoint": str(args.checkpoint.resolve()), "device": "cpu",
                                           "cpu_threads": 1}}
        if args.inference_steps is not None:
            doc["services"]["d"]["params"]["inference_steps"] = args.inference_steps
        doc["services"]["wbc"]["params"]["policy_id"] = first
        if prop is not None:
            doc["services"]["sim"]["params"]["prop"] = prop

    compose = isolated_copy(ROOT / "compose" / "sim.yaml", args.out, edit)
    swapped: dict = {}

    def during(t_s: float, _watch) -> bool:
        if args.swap_after_s is not None and not swapped and t_s > args.swap_after_s:
            r = subprocess.run([sys.executable, "-m", "umi_core.cli", "policy", "use", "d", "--compose", str(compose)],
                               capture_output=True, text=True, timeout=60)
            swapped["at_s"], swapped["rc"] = t_s, r.returncode
        return t_s > args.seconds

    ep = run_episode(compose, args.out / "rec", timeout_s=args.seconds + 60.0, during=during,
                     overrides=[f"policy.generate.duration_s={args.seconds + 5.0:g}"])
    pos, width, t, chunks, d_status, prop_events = [], [], [], [], None, []
    for m in read_messages(ep.recording):
        if m.topic.endswith("/ee/state"):
            q = m.message.tcp_in_task.position_m
            pos.append([q.x, q.y, q.z])
            width.append(m.message.gripper_width_m)
            t.append(m.message.header.stamp_ns / 1e9)
        elif m.topic.endswith("/ee/trajectory") and m.message.policy_id == "d":
            w = m.message.waypoints
            chunks.append((np.array([x.time_ns for x in w]) * 1e-9,
                           np.array([[x.tcp_in_task.position_m.x, x.tcp_in_task.position_m.y,
                                      x.tcp_in_task.position_m.z] for x in w])))
        elif m.topic.endswith("/svc/d/status"):
            d_status = m.message
        elif m.topic.endswith("/svc/sim/status") and " prop " in m.message.last_event:
            if m.message.last_event not in prop_events:
                prop_events.append(m.message.last_event)
    pos_m, t_s = np.asarray(pos), np.asarray(t)
    step_m = np.linalg.norm(np.diff(pos_m, axis=0), axis=1)
    s = ep.summary
    print(json.dumps({
        **({"demos": demo_motion(args.demos)} if args.demos else {}),
        "tcp_path_m_per_s": float(step_m.sum() / max(t_s[-1] - t_s[0], 1e-3)),
        "checkpoint": str(args.checkpoint), "followed_first": first, "swap": swapped,
        "pos_err_cm": s["pos_err_cm"], "orn_err_deg": s["orn_err_deg"], "fell": s["fell"],
        # The WBC counts every chunk it took up ("trajectories") and those it refused among them.
        "trajectories_accepted": s["wbc"].get("trajectories", 0.0) - s["wbc"].get("rejected_trajectories", 0.0),
        "trajectories_refused": s["wbc"].get("rejected_trajectories"),
        "tcp_path_m": float(step_m.sum()),
        "tcp_speed_p995_mps": float(np.percentile(step_m / np.maximum(np.diff(t_s), 1e-3), 99.5)),
        "gripper_min_m": float(min(width)), "gripper_max_m": float(max(width)),
        # How well d kept its task's rate, and how far each chunk starts from where the one before it had the TCP
        # at that time (a policy that commits to a motion: small; one that changes its mind each chunk: large).
        "d": {"loop_rate_hz": d_status.loop_rate_hz, "target_rate_hz": d_status.target_rate_hz,
              **{k: d_status.metrics.get(k) for k in ("infer_p50_ms", "infer_p99_ms", "inferences",
                                                     "dropped_late_steps")},
              "chunk_disagreement_cm_p50": chunk_disagreement_cm(chunks)} if d_status is not None else None,
        **({"prop": prop, "prop_events": prop_events} if prop is not None else {}),
        "recording": str(ep.recording),
    }))


def demo_prop(dataset: Path | None, episode: int) -> dict:
    """Where demonstration ``episode`` of ``dataset`` had its object (umi_policy.sim_demos writes it there)."""
    from umi_traj.replay_buffer import open_replay_buffer

    if dataset is None:
        sys.exit("--prop-episode needs --demos: the dataset whose demonstration places the object")
    with open_replay_buffer(dataset) as root:
        props = dict(root.attrs).get("umi_on_legs", {}).get("props")
    if not props or not 0 <= episode < len(props) or props[episode] is None:
        sys.exit(f"{dataset}: no object placed for episode {episode} (datasets rendered with the scene's prop "
                 f"record one per grasping demonstration; this one has {len(props or [])})")
    return props[episode]


def chunk_disagreement_cm(chunks: list[tuple[np.ndarray, np.ndarray]]) -> float | None:
    """Median distance between a chunk's first target and the previous chunk's target at that time (cm)."""
    gaps = [np.linalg.norm(p1[0] - np.array([np.interp(t1[0], t0, p0[:, i]) for i in range(3)]))
            for (t0, p0), (t1, p1) in zip(chunks, chunks[1:], strict=False) if t0[0] <= t1[0] <= t0[-1]]
    return float(100.0 * np.median(gaps)) if gaps else None


def demo_motion(dataset: Path) -> dict:
    """How much the demonstrated TCP moves: path per second, the episodes' mean 99.5th-percentile speed, the
    gripper's range (what the loop's figures compare with)."""
    from umi_traj.replay_buffer import UMI_FPS, episode_bounds, open_replay_buffer

    with open_replay_buffer(dataset) as root:
        bounds = episode_bounds(root, dataset)
        pos, width = root["data"]["robot0_eef_pos"][:], root["data"]["robot0_gripper_width"][:]
    speeds = [np.linalg.norm(np.diff(pos[a:b], axis=0), axis=1) * UMI_FPS for a, b in bounds]
    return {"episodes": len(bounds),
            "tcp_path_m_per_s": float(sum(v.sum() for v in speeds) / sum(b - a for a, b in bounds)),
            "tcp_speed_p995_mps": float(np.mean([np.percentile(v, 99.5) for v in speeds])),
            "gripper_min_m": float(width.min()), "gripper_max_m": float(width.max())}


if __name__ == "__main__":
    main()
