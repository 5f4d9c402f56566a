"""The GPU-machine part of issue 6's bench: `umi bench policy`'s inference variants at UMI's size.

    python tools/device/policy_job.py [--runs 50] [--horizon 64] [--encoder vit_base_patch16_clip_224.openai]

writes $OUT/bench.json (commit it as docs/results/policy/bench.json). The machine has torch, timm and
torchvision, not diffusers: carry its wheel (../shared/gpu-bundle, or .whl as the device README says:
diffusers is pure Python; its needs are there). The end-to-end part needs the service runtime (pydantic), which
the machine lacks: it runs where the full install is (`umi bench policy`).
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
    args = p.parse_args()
    from umi_policy.bench import bench_policy, inference_bench

    result = inference_bench(bench_policy(args.encoder, args.horizon), runs=args.runs)
    result["command"] = f"python tools/device/policy_job.py --runs {args.runs} --horizon {args.horizon}"
    out = Path(os.environ.get("OUT", "/tmp/out"))
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench.json").write_text(json.dumps(result, indent=1))
    print(json.dumps(result))
