"""Where the UMI-size sampler's time goes on a GPU, and what candidate speed-ups give (issue 6's 15 ms target).

    python tools/device/policy_profile.py [--runs 30] [--variants base,cudnn_benchmark,compile,compile_bf16]

writes $OUT/policy_profile.json:
- ``profile``: the CUDA kernels of one eager sampling (torch.profiler): their summed time against the wall time
  tells whether the graphed loop is bound by kernel time (a faster kernel helps) or by the gaps between small
  kernels (fewer kernels, i.e. fusion, helps); the top kernels by time.
- ``variants``: p50/p99 of the CUDA-graphed sampler as it is (``base``), with cuDNN's autotuner on
  (``cudnn_benchmark``), with the U-Net's convolutions as matrix products (``matmul_conv``), with bf16 weights
  (``bf16_weights``), with the U-Net and encoder compiled by TorchInductor under the graph (``compile``,
  ``compile_bf16``, ``matmul_conv_compile``; ``compile_max_autotune[_bf16]`` on request: minutes to build),
  each timed in alternating rounds against ``base`` in this one process; each variant's largest deviation from
  ``base``'s actions for the same noise, and its build time.
Same machine requirements as tools/device/policy_job.py (the .whl/ wheels for diffusers).
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import time
from pathlib import Path

import torch


def kernel_profile(policy, obs) -> dict:
    from torch.profiler import ProfilerActivity, profile

    from umi_policy.fast import Sampler

    sampler = Sampler(policy, obs)
    sampler(obs)
    torch.cuda.synchronize()
    with profile(activities=[ProfilerActivity.CPU, ProfilerActivity.CUDA]) as prof:
        t = time.perf_counter()
        sampler(obs)
        torch.cuda.synchronize()
        wall_ms = (time.perf_counter() - t) * 1e3
    # Kernel rows only (device_type CUDA): an aten op's row also carries its kernels' time, which would count twice.
    kernels = [e for e in prof.key_averages() if e.device_type.name == "CUDA"]
    kernels.sort(key=lambda e: e.self_device_time_total, reverse=True)
    total_us = sum(e.self_device_time_total for e in kernels)
    return {"eager_wall_ms": wall_ms, "kernel_time_ms": total_us / 1e3,
            "kernel_launches": sum(e.count for e in kernels if e.self_device_time_total > 0),
            "top": [{"name": e.key[:120], "calls": e.count, "ms": e.self_device_time_total / 1e3}
                    for e in kernels[:20]]}


def build(name: str, policy, obs):
    from umi_policy.fast import Sampler, compiled_copy, matmul_convs

    bf16 = name.endswith("bf16")
    if name == "base":
        return Sampler(policy, obs, graph=True)
    if name == "cudnn_benchmark":
        torch.backends.cudnn.benchmark = True
        try:
            return Sampler(policy, obs, graph=True)
        finally:
            torch.backends.cudnn.benchmark = False
    if name == "bf16_weights":  # weights stored in bf16: autocast casts no weight per call (activations only)
        p = copy.deepcopy(policy)
        p.model.to(torch.bfloat16)
        p.obs_encoder.to(torch.bfloat16)
        return Sampler(p, obs, graph=True, bf16=True)
    if name == "matmul_conv":
        p = copy.deepcopy(policy)
        matmul_convs(p.model)
        return Sampler(p, obs, graph=True)
    if name in ("compile", "compile_bf16"):
        return Sampler(compiled_copy(policy, gemm_convs=False), obs, graph=True, bf16=bf16)
    if name in ("compile_max_autotune", "compile_max_autotune_bf16"):
        return Sampler(compiled_copy(policy, gemm_convs=False, mode="max-autotune-no-cudagraphs"), obs, graph=True,
                       bf16=bf16)
    if name in ("matmul_conv_compile", "matmul_conv_compile_bf16", "matmul_conv_compile_tf32"):
        # TF32: the kernels chosen while compiling and capturing stay in this graph; base keeps fp32.
        return Sampler(policy, obs, graph=True, bf16=bf16, compiled=True, tf32=name.endswith("tf32"))
    raise SystemExit(f"unknown variant {name!r}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--variants", default="base,cudnn_benchmark,matmul_conv,bf16_weights,compile,compile_bf16,"
                                          "matmul_conv_compile")
    ap.add_argument("--encoder", default="vit_base_patch16_clip_224.openai")
    args = ap.parse_args()
    from umi_policy.bench import _pct, bench_policy, example_obs

    out = Path(os.environ.get("OUT", "/tmp/out"))
    out.mkdir(parents=True, exist_ok=True)
    policy = bench_policy(args.encoder, 64)
    obs = example_obs(policy)
    result: dict = {"gpu": torch.cuda.get_device_name(), "torch": torch.__version__,
                    "command": f"python tools/device/policy_profile.py --runs {args.runs} --variants {args.variants}"}
    result["profile"] = kernel_profile(policy, obs)
    print(json.dumps(result["profile"])[:3000], flush=True)
    # Each variant is built, then timed in alternating rounds against base, and the file is rewritten: a variant
    # that takes the call's time limit to build leaves the earlier ones' numbers.
    base = build("base", policy, obs)
    ref = base(obs, torch.Generator(device="cuda").manual_seed(3))
    result["variants"], result["errors"] = {}, {}

    def timed(s) -> float:
        torch.cuda.synchronize()
        t = time.perf_counter()
        s(obs)
        torch.cuda.synchronize()
        return (time.perf_counter() - t) * 1e3

    for name in args.variants.split(","):
        if name == "base":
            continue
        t_build = time.perf_counter()
        try:
            sampler = build(name, policy, obs)
        except Exception as e:  # one failing variant must not cost the others
            result["errors"][name] = f"{type(e).__name__}: {str(e)[:400]}"
            print(f"{name} failed: {result['errors'][name]}", flush=True)
            continue
        build_s = time.perf_counter() - t_build
        ours, theirs = [], []
        for _ in range(args.runs):
            theirs.append(timed(base))
            ours.append(timed(sampler))
        row = {**_pct(ours), "base": _pct(theirs), "build_s": build_s,
               "max_abs_vs_base": float((sampler(obs, torch.Generator(device="cuda").manual_seed(3)) - ref)
                                        .abs().max())}
        row["speedup_p50_vs_base"] = row["base"]["p50_ms"] / row["p50_ms"]
        result["variants"][name] = row
        (out / "policy_profile.json").write_text(json.dumps(result, indent=1))
        print(name, json.dumps(row), flush=True)
        del sampler
    (out / "policy_profile.json").write_text(json.dumps(result, indent=1))
