"""The GPU-machine part of issue 6's bench: `umi bench policy`'s inference variants at UMI's size.

    python tools/device/policy_job.py [--runs 50] [--horizon 64] [--encoder vit_base_patch16_clip_224.openai]

writes $OUT/bench.json (commit it as docs/results/policy/bench.json). The machine has torch, timm and
torchvision, not diffusers, omegaconf or pydantic: carry their cp312 wheels (a git-ignored .whl/ folder:
diffusers, importlib_metadata, omegaconf, pyyaml, dill, pydantic, pydantic_core, annotated_types,
typing_inspection, typing_extensions) and install them with
`python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl/*.whl` after the bundle (which brings
zenoh). Then the end-to-end part (the server as its own process, through Zenoh) runs too; `--no-e2e` skips it.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--runs", type=int, default=50)
    p.add_argument("--horizon", type=int, default=64)
    p.add_argument("--encoder", default="vit_base_patch16_clip_224.openai")
    p.add_argument("--e2e-s", type=float, default=10.0, help="seconds of end-to-end timing")
    p.add_argument("--no-e2e", dest="e2e", action="store_false")
    p.add_argument("--e2e-optimize", default="cuda_graph", help="the server's optimize parameter")
    p.add_argument("--e2e-tf32", action="store_true", help="the server's tf32 parameter")
    args = p.parse_args()
    from umi_policy.bench import bench_policy, e2e_bench, inference_bench

    out = Path(os.environ.get("OUT", "/tmp/out"))
    out.mkdir(parents=True, exist_ok=True)
    policy = bench_policy(args.encoder, args.horizon)
    result = inference_bench(policy, runs=args.runs)
    result["command"] = (f"python tools/device/policy_job.py --runs {args.runs} --horizon {args.horizon} "
                         f"--encoder {args.encoder}"
                         + (f" --e2e-s {args.e2e_s} --e2e-optimize {args.e2e_optimize}"
                            + (" --e2e-tf32" if args.e2e_tf32 else "") if args.e2e else " --no-e2e"))
    (out / "bench.json").write_text(json.dumps(result, indent=1))
    print(json.dumps(result), flush=True)
    if args.e2e:
        try:
            result["e2e"] = e2e_bench(policy, seconds=args.e2e_s, optimize=args.e2e_optimize, tf32=args.e2e_tf32)
        except Exception as e:  # the inference numbers above stay; the failure is reported beside them
            result["e2e"] = {"error": f"{type(e).__name__}: {e}"}
        (out / "bench.json").write_text(json.dumps(result, indent=1))
        print(json.dumps(result["e2e"]), flush=True)
