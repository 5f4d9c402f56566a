"""The CPU benchmarks of issues 2 and 5 on the GPU machine's CPU (absolute times count only from there).

    python tools/device/cpu_bench_job.py [--parts bus,wbc,stack]

= `umi bench bus --json` and `umi bench wbc --json` (the machine lacks the full install, so their functions are
called directly); writes $OUT/cpu_bench.json. Needs the offline bundle (zenoh, mujoco, mcap) and the .whl/
wheels of tools/device/policy_job.py (pydantic, protobuf 7, onnxruntime; for the stack part also zstandard and
lz4, which the recorder's MCAP writer needs: mcap raises UnsupportedCompressionError without zstandard, most
likely why the first run on that machine, without them, saw the recorder exit
at start-up), installed into their own folder first on PYTHONPATH.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import traceback
from dataclasses import asdict
from pathlib import Path

from egl import egl_renders  # tools/device/egl.py, beside this script


def _can_render_egl(result: dict) -> bool:
    """The sim's wrist camera renders offscreen. With EGL there, the stack runs as compose/sim.yaml says
    (MUJOCO_GL=egl for every child); without, it runs without the camera (and the probe's error is kept)."""
    ok, why = egl_renders()
    result["egl_probe"] = "works" if ok else why
    if ok:
        os.environ["MUJOCO_GL"] = "egl"
    print(f"EGL rendering: {'works' if ok else 'not available; the stack runs without the camera'}", flush=True)
    return ok


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--parts", default="bus,wbc,stack")
    p.add_argument("--rounds", type=int, default=2000)
    p.add_argument("--stack-s", type=float, default=10.0)
    args = p.parse_args()
    out_dir = Path(os.environ.get("OUT", "/tmp/out"))
    out_dir.mkdir(parents=True, exist_ok=True)
    result: dict = {"machine": platform.node(), "cpus": os.cpu_count(),
                    "command": f"python tools/device/cpu_bench_job.py --parts {args.parts}"}
    parts = args.parts.split(",")

    def run(name: str, fn) -> None:
        try:
            result[name] = fn()
        except Exception as e:  # one part failing leaves the others' numbers
            result[name] = {"error": f"{type(e).__name__}: {e}", "trace": traceback.format_exc()[-2000:]}
        (out_dir / "cpu_bench.json").write_text(json.dumps(result, indent=1))
        print(name, json.dumps(result[name])[:3000], flush=True)

    if "bus" in parts:
        from umi_core.bench import run_bus_bench

        for k in range(3):
            run(f"bus_{k}", lambda: asdict(run_bus_bench(rounds=args.rounds)))
    if "wbc" in parts:
        from umi_wbc.bench import run_wbc_compute_bench

        run("wbc_compute", lambda: run_wbc_compute_bench(3000, 0))
    if "stack" in parts:
        from umi_wbc.bench import run_wbc_stack_bench

        overrides = [] if _can_render_egl(result) else ["sim.camera_rate_hz=0"]
        result["stack_overrides"] = overrides  # said beside the numbers: without a camera, one load fewer
        run("wbc_stack", lambda: run_wbc_stack_bench(args.stack_s, "compose/sim.yaml", overrides))
        if "error" in result["wbc_stack"]:  # the services' own words on why, since the machine is gone after
            from umi_core import launcher
            from umi_core.compose import load

            logs = launcher.composition_dir(load("compose/sim.yaml", check_params=False).name) / "logs"
            result["wbc_stack"]["log_tails"] = {p.name: p.read_text(errors="replace")[-1500:]
                                                for p in sorted(logs.glob("*.log"))}
            (out_dir / "cpu_bench.json").write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
