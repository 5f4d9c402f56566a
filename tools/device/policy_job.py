"""The GPU-machine part of issue 6's bench: `umi bench policy`'s inference variants at UMI's size.

    python tools/device/policy_job.py [--runs 50] [--horizon 64] [--encoder vit_base_patch16_clip_224.openai]
                                      [--no-inference] [--e2e-s 10] [--e2e-servers cuda_graph_compiled+tf32,cuda_graph]

writes $OUT/bench.json (commit it as docs/results/policy/bench.json). The machine has torch, timm and
torchvision, not diffusers, omegaconf or pydantic: carry their cp312 wheels (a git-ignored .whl/ folder:
diffusers, importlib_metadata, omegaconf, pyyaml, dill, pydantic, pydantic_core, annotated_types,
typing_inspection, typing_extensions) and install them with
`python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl/*.whl` after the bundle (which brings
zenoh). Then the end-to-end part (the server as its own process, through Zenoh) runs too, once per server of
`--e2e-servers`; `--no-e2e` skips it.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path


def server_specs(text: str) -> list[tuple[str, bool]]:
    """"cuda_graph,cuda_graph_compiled+tf32" -> [("cuda_graph", False), ("cuda_graph_compiled", True)]."""
    return [(spec.removesuffix("+tf32"), spec.endswith("+tf32")) for spec in text.split(",") if spec]


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--runs", type=int, default=50)
    p.add_argument("--horizon", type=int, default=64)
    p.add_argument("--encoder", default="vit_base_patch16_clip_224.openai")
    p.add_argument("--no-inference", dest="inference", action="store_false",
                   help="skip the in-process variants (only the end-to-end runs)")
    p.add_argument("--e2e-s", type=float, default=10.0, help="seconds of end-to-end timing per server")
    p.add_argument("--no-e2e", dest="e2e", action="store_false")
    p.add_argument("--e2e-servers", default="cuda_graph",
                   help="the servers timed end to end, one after the other: their optimize parameter, +tf32 for "
                        "tf32: true, comma-separated (e.g. cuda_graph_compiled+tf32,cuda_graph)")
    args = p.parse_args()
    from umi_policy.bench import bench_policy, e2e_bench, inference_bench

    out = Path(os.environ.get("OUT", "/tmp/out"))
    out.mkdir(parents=True, exist_ok=True)
    policy = bench_policy(args.encoder, args.horizon)
    result = inference_bench(policy, runs=args.runs) if args.inference else {}
    result["command"] = (f"python tools/device/policy_job.py --runs {args.runs} --horizon {args.horizon} "
                         f"--encoder {args.encoder}" + ("" if args.inference else " --no-inference")
                         + (f" --e2e-s {args.e2e_s} --e2e-servers {args.e2e_servers}" if args.e2e else " --no-e2e"))
    (out / "bench.json").write_text(json.dumps(result, indent=1))
    print(json.dumps(result), flush=True)
    if args.e2e:
        result["e2e"] = {}
        for optimize, tf32 in server_specs(args.e2e_servers):
            name = optimize + ("+tf32" if tf32 else "")
            try:
                result["e2e"][name] = e2e_bench(policy, seconds=args.e2e_s, optimize=optimize, tf32=tf32)
            except Exception as e:  # the numbers before stay; the failure is reported beside them
                result["e2e"][name] = {"error": f"{type(e).__name__}: {e}"}
            (out / "bench.json").write_text(json.dumps(result, indent=1))  # each server's result as it comes
            print(json.dumps({name: result["e2e"][name]}), flush=True)
