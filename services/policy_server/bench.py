"""`umi bench policy`: inference latency of the diffusion policy, eager vs optimised, side by side in one run,
and the end-to-end observation -> trajectory latency through Zenoh.

Inference: batch 1, UMI's size by default (the encoder ``vit_base_patch16_clip_224.openai``, 2 frames at 224 px,
UMI's low-dim keys, 16 DDIM steps, a 64-step output as the toss task's), random weights (latency does not depend
on them). Variants, timed in alternating rounds: eager fp32; on a GPU also eager bf16 and the CUDA graph (fp32
and bf16, umi_policy.fast). ``encoder="none"``: a low-dim-only policy (for a CPU check of the tool).

End to end: the policy server (umi_policy.server) in its own process with the same model, this process sending
it JPEG frames at 25 Hz and ee/state at 50 Hz; latency = arrival of each ee/trajectory here - the capture stamp of
the observation it answers (its header stamp): JPEG decode, history building, inference and two Zenoh hops.
"""

from __future__ import annotations

import contextlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import torch

from umi_policy.diffusion import DiffusionPolicy, PolicyConfig
from umi_policy.fast import Sampler
from umi_policy.pose_repr import ROT6D
from umi_policy.umi_ckpt import save_checkpoint, umi_config

UMI_ENCODER = "vit_base_patch16_clip_224.openai"


def bench_policy(encoder: str = UMI_ENCODER, horizon: int = 64, down_dims: tuple[int, ...] = (256, 512, 1024),
                 device: str | None = None) -> DiffusionPolicy:
    """A randomly initialised policy of the benchmark's shape, normalisers set (identity-like ranges)."""
    cfg = PolicyConfig(horizon=horizon, down_dims=down_dims, encoder=encoder if encoder != "none" else UMI_ENCODER,
                       rgb_keys=() if encoder == "none" else ("camera0_rgb",))
    return random_policy(cfg).to(device or ("cuda:0" if torch.cuda.is_available() else "cpu")).eval()


def random_policy(cfg: PolicyConfig, seed: int = 0) -> DiffusionPolicy:
    """A policy of this configuration with seeded random weights and set normalisers (ranges of +-0.5, rotations
    and images as they are): what timing and shape checks need, without data."""
    torch.manual_seed(seed)
    policy = DiffusionPolicy(cfg)
    g = torch.Generator().manual_seed(seed)
    for key, (dim, _h) in cfg.low_dim_obs.items():
        policy.normalizer.fit_range(key, torch.rand(64, dim, generator=g) - 0.5,
                                    identity_dims=slice(None) if "rot" in key else None)
    policy.normalizer.fit_range("action", torch.rand(64, cfg.action_dim, generator=g) - 0.5, identity_dims=ROT6D)
    for key in cfg.rgb_keys:
        policy.normalizer.set_identity(key, 1)
    return policy


def example_obs(policy: DiffusionPolicy) -> dict[str, torch.Tensor]:
    c, dev = policy.cfg, next(policy.parameters()).device
    obs = {k: torch.zeros(1, h, d, device=dev) for k, (d, h) in c.low_dim_obs.items()}
    for key in c.rgb_keys:
        obs[key] = torch.rand(1, c.n_obs_steps, 3, c.image_size_px, c.image_size_px, device=dev)
    return obs


def _pct(ms: list[float]) -> dict[str, float]:
    return {"p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)),
            "mean_ms": statistics.fmean(ms)}


def inference_bench(policy: DiffusionPolicy, runs: int = 50, warmup: int = 3) -> dict:
    device = next(policy.parameters()).device
    obs = example_obs(policy)
    variants = {"eager_fp32": Sampler(policy, obs)}
    if device.type == "cuda":
        variants["eager_bf16"] = Sampler(policy, obs, bf16=True)
        variants["graph_fp32"] = Sampler(policy, obs, graph=True)
        variants["graph_bf16"] = Sampler(policy, obs, graph=True, bf16=True)
        variants["graph_compiled_fp32"] = Sampler(policy, obs, graph=True, compiled=True)
        variants["graph_compiled_tf32"] = Sampler(policy, obs, graph=True, compiled=True, tf32=True)
    times: dict[str, list[float]] = {k: [] for k in variants}
    gen = torch.Generator(device=device).manual_seed(0)

    def once(sampler) -> float:
        if device.type == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        out = sampler(obs, gen)
        if device.type == "cuda":
            torch.cuda.synchronize()
        assert torch.isfinite(out).all()
        return (time.perf_counter() - t0) * 1e3

    for sampler in variants.values():
        for _ in range(warmup):
            once(sampler)
    for _ in range(runs):  # alternating rounds: every variant sees the same machine state
        for name, sampler in variants.items():
            times[name].append(once(sampler))
    out: dict = {name: _pct(ts) for name, ts in times.items()}
    base = out["eager_fp32"]["p50_ms"]
    for name in variants:
        out[name]["speedup_p50_vs_eager_fp32"] = base / out[name]["p50_ms"]
    best = min(out, key=lambda k: out[k]["p50_ms"])
    encoder = sum(p.numel() for p in policy.obs_encoder.parameters())
    unet = sum(p.numel() for p in policy.model.parameters())
    out.update(best=best, best_p50_ms=out[best]["p50_ms"], device=str(device),
               gpu=torch.cuda.get_device_name(device) if device.type == "cuda" else None,
               params_m={"encoder": encoder / 1e6, "unet": unet / 1e6}, runs=runs,
               encoder=policy.cfg.encoder if policy.cfg.rgb_keys else None, frames=policy.cfg.n_obs_steps,
               ddim_steps=policy.cfg.num_inference_steps, horizon=policy.cfg.horizon)
    # Agreement: the graph replays the same computation as the eager loop (fp32 to float tolerance).
    if "graph_fp32" in variants:
        a = variants["eager_fp32"](obs, torch.Generator(device=device).manual_seed(7))
        b = variants["graph_fp32"](obs, torch.Generator(device=device).manual_seed(7))
        out["graph_vs_eager_max_abs"] = float((a - b).abs().max())
        c = variants["graph_compiled_fp32"](obs, torch.Generator(device=device).manual_seed(7))
        out["compiled_vs_eager_max_abs"] = float((a - c).abs().max())  # GEMM vs cuDNN (TF32) rounding
        c = variants["graph_compiled_tf32"](obs, torch.Generator(device=device).manual_seed(7))
        out["compiled_tf32_vs_eager_max_abs"] = float((a - c).abs().max())
    return out


COMPOSE = """
name: policyserver
robot: {robot}
network:
  hosts:
    local: {{mode: peer, connect: ["tcp/127.0.0.1:{port}"], listen: ["tcp/127.0.0.1:0"]}}
services:
  policy: {{host: local, run: "umi_policy.server:PolicyServer", params: {params}}}
"""


@contextlib.contextmanager
def server_process(work_dir: Path, params: dict, logs: list[str] | None = None) -> Iterator[tuple]:
    """The policy server (service "policy") as its own process on loopback, meeting this process's router
    session: yields (bus, process); stops it afterwards and appends its output to ``logs``."""
    from umi_core.bench import free_port
    from umi_core.bus import Bus, zenoh_config
    from umi_core.launcher import terminate_child

    port = free_port()
    robot = f"p{port}"
    path = Path(work_dir) / f"policy-{port}.yaml"
    path.write_text(COMPOSE.format(robot=robot, port=port, params=json.dumps(params)))
    bus = Bus(zenoh_config(mode="router", listen=[f"tcp/127.0.0.1:{port}"]), robot=robot)
    env = {k: v for k, v in os.environ.items() if not k.startswith("UMI_")} | {"PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "umi_core.run", str(path), "policy"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        yield bus, proc
    finally:
        out = terminate_child(proc, timeout_s=20)
        if logs is not None:
            logs.append(out)
        bus.close()


def e2e_bench(policy: DiffusionPolicy, seconds: float = 10.0, optimize: str = "cuda_graph",
              tf32: bool = False) -> dict:
    """The server as a process, fed frames and TCP states from here; latency of its chunks. ``optimize`` and
    ``tf32``: the server's parameters of the same names."""
    device = str(next(policy.parameters()).device)
    logs: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        ckpt = save_checkpoint(Path(tmp) / "bench.ckpt", policy.cpu(),
                               umi_config(policy.cfg, down_sample_steps=5, task="toss", executed_steps=40,
                                          frequency_hz=12.0))
        policy.to(device)
        params = {"checkpoint": str(ckpt), "device": device, "task": "toss", "optimize": optimize, "tf32": tf32}
        try:
            with server_process(Path(tmp), params, logs) as (bus, proc):
                got = _e2e_run(policy, bus, proc, seconds)
        except RuntimeError as exc:  # the server's own output says why it stopped or stalled
            raise RuntimeError(f"{exc}; its output ends: {''.join(logs)[-1500:]}") from exc
    server = got.pop("server")
    return {"chunks": len(got["latencies"]), "chunks_per_s": len(got["latencies"]) / seconds,
            **{f"e2e_{k}": v for k, v in _pct(got["latencies"]).items()},
            "server_infer_p50_ms": server.get("infer_p50_ms"), "server_infer_p99_ms": server.get("infer_p99_ms"),
            "optimize": optimize if device.startswith("cuda") else "none", "tf32": tf32}


def _e2e_run(policy: DiffusionPolicy, bus, proc, seconds: float) -> dict:
    """Feed the running server from here (JPEG frames at 25 Hz, ee/state at 50 Hz) and time its chunks."""
    import cv2

    from umi_core import msgs

    latencies: list[float] = []
    statuses: list = []
    stop = threading.Event()
    bus.subscriber("ee/trajectory", lambda m: latencies.append((time.time_ns() - m.header.stamp_ns) / 1e6))
    bus.subscriber("svc/status", statuses.append, name="policy")
    ee_pub, cam_pub = bus.publisher("ee/state"), bus.publisher("camera/wrist")
    px = policy.cfg.image_size_px
    _, jpeg = cv2.imencode(".jpg", np.random.default_rng(0).integers(0, 255, (px, px, 3), np.uint8))

    def feed() -> None:
        k = 0
        while not stop.is_set():
            ee = msgs.EEState(gripper_width_m=0.05)
            ee.tcp_in_task.position_m.z = 0.4
            ee.tcp_in_task.orientation.w = 1.0
            ee_pub.publish(ee)
            if policy.cfg.rgb_keys and k % 2 == 0:  # frames at 25 Hz
                cam_pub.publish(msgs.CompressedImage(format="jpeg", data=jpeg.tobytes(), width_px=px, height_px=px))
            k += 1
            time.sleep(0.02)

    threading.Thread(target=feed, daemon=True).start()
    try:
        deadline = time.monotonic() + 300.0  # start-up: imports, the model, the warm-up (and the capture)
        while not latencies and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.1)
        if not latencies:
            raise RuntimeError("the policy server " + ("exited" if proc.poll() is not None else
                                                       "sent no trajectory in 300 s"))
        latencies.clear()
        time.sleep(seconds)
        if not latencies:
            raise RuntimeError(f"the policy server sent no trajectory in the {seconds:g} s timed (its chunks "
                               "come less often than that: time it for longer)")
        return {"latencies": list(latencies), "server": dict(statuses[-1].metrics) if statuses else {}}
    finally:
        stop.set()
