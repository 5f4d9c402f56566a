"""Faster sampling and `umi bench policy` (issue 6, items 4 and 6, the CPU part): the sampler that the server
uses gives what DiffusionPolicy.predict_action gives; the bench runs end to end and prints its keys. The CUDA
graph and bf16 variants need a GPU (the bench adds them there)."""

from __future__ import annotations

import json

import pytest
import torch
from helpers import umi_cli

from umi_policy.bench import bench_policy, example_obs
from umi_policy.fast import Sampler


def test_eager_sampler_equals_predict_action():
    policy = bench_policy("none", horizon=16, down_dims=(32, 64), device="cpu")
    obs = {k: v + 0.1 for k, v in example_obs(policy).items()}
    a = policy.predict_action(obs, generator=torch.Generator().manual_seed(4))
    b = Sampler(policy, obs)(obs, torch.Generator().manual_seed(4))
    assert torch.allclose(a, b, atol=1e-6)
    with pytest.raises(ValueError, match="CUDA device"):
        Sampler(policy, obs, graph=True)


def test_bench_cli_prints_latencies_and_the_end_to_end_path(tmp_path):
    out = umi_cli("bench", "policy", "--encoder", "none", "--down-dims", "32,64", "--horizon", "16", "--runs", "5",
                  "--e2e-seconds", "3", "--device", "cpu", "--out", str(tmp_path / "bench.json"), "--json",
                  timeout_s=400)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["eager_fp32"]["p50_ms"] > 0 and r["best"] == "eager_fp32" and r["device"] == "cpu"
    e = r["e2e"]
    assert e["chunks"] > 0 and e["e2e_p50_ms"] > 0 and e["server_infer_p50_ms"] > 0
    assert json.loads((tmp_path / "bench.json").read_text())["ddim_steps"] == 16


def test_a_server_that_dies_in_the_end_to_end_bench_says_why():
    # Its output comes with the error: on the GPU machine a server crash read only "the policy server exited".
    from umi_policy.bench import e2e_bench

    policy = bench_policy("none", horizon=16, down_dims=(32, 64), device="cpu")
    with pytest.raises(RuntimeError, match="the policy server exited; its output ends:.*optimize"):
        e2e_bench(policy, seconds=1.0, optimize="no_such_mode")
