"""Freeze one service of the sim stack mid-episode, as a starved or preempted process looks to the others.

    .venv/bin/python tools/stall_episode.py --service wbc --stall-s 0.4 --at-s 6.0 [--runs 4] [--json]

Runs compose/sim.yaml (a copy: own port, robot name and state dir) tracking the replay policy's toss; ``at_s``
seconds into tracking it sends the service's process SIGSTOP and, ``stall_s`` later, SIGCONT. Prints per run
whether the robot fell, the WBC's mode at the end, the mean position error and the WBC's events around the stall
(docs/wbc_service.md, "A stalled WBC").
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

from umi_core import launcher
from umi_wbc.simloop import isolated_copy, run_episode, stall_process

ROOT = Path(__file__).resolve().parents[1]


def stalled_episode(service: str, stall_s: float, at_s: float, work: Path, track_s: float = 16.0) -> dict:
    os.environ[launcher.STATE_DIR_ENV] = str(work / "state")
    doc: dict = {}
    compose = isolated_copy(ROOT / "compose" / "sim.yaml", work, doc.update)  # the copy as written
    if service not in doc["services"]:
        raise SystemExit(f"no service {service!r} in compose/sim.yaml: use one of {', '.join(doc['services'])}")
    state: dict = {}

    def during(t_s: float, watch) -> bool:
        if "stalled_at_s" not in state and t_s > at_s:
            stall_process(launcher.child_pid(doc["name"], service), stall_s)
            state["stalled_at_s"] = t_s
        return t_s > track_s

    s = run_episode(compose, work / "rec", timeout_s=track_s + 60.0, during=during,
                    overrides=[f"policy.generate.duration_s={track_s + 4.0:g}"]).summary
    return {"service": service, "stall_s": stall_s, "stalled_at_s": state.get("stalled_at_s"), "fell": s["fell"],
            "fell_at_s": s.get("fell_at_s"), "final_mode": s["wbc"].get("mode"), "pos_err_cm": s["pos_err_cm"],
            "wbc_events": [e for e in s["events"] if e.startswith("wbc:")]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--service", default="wbc", help="the compose/sim.yaml service to freeze (sim, wbc, odom, ...)")
    p.add_argument("--stall-s", type=float, default=0.4)
    p.add_argument("--at-s", type=float, default=6.0, help="seconds into tracking")
    p.add_argument("--runs", type=int, default=1)
    p.add_argument("--json", action="store_true", help="one JSON object per run")
    a = p.parse_args()
    for k in range(a.runs):
        with tempfile.TemporaryDirectory() as tmp:
            r = stalled_episode(a.service, a.stall_s, a.at_s, Path(tmp))
        if a.json:
            print(json.dumps(r), flush=True)
        else:
            print(f"run {k + 1}: fell {r['fell']}, final mode {r['final_mode']}, pos err {r['pos_err_cm']:.2f} cm; "
                  + " | ".join(e for e in r["wbc_events"] if "STAND" in e or "HOLD" in e), flush=True)


if __name__ == "__main__":
    main()
