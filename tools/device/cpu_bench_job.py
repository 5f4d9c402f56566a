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

        run("wbc_stack", lambda: run_wbc_stack_bench(args.stack_s, "compose/sim.yaml"))


if __name__ == "__main__":
    main()
