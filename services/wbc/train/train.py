"""`umi wbc train`: PPO (rsl-rl-lib's OnPolicyRunner) on the WBC environment; resumable; exports the controller.

A run directory holds rsl-rl's checkpoints (model_<it>.pt, resumable with --resume), TensorBoard logs, the
configuration (config.json) and, at the end, the exported controller (controller.pt / .onnx / .json).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import torch

from umi_traj.trajset import TrajectorySet
from umi_wbc.controller import controller_metadata
from umi_wbc.train.config import Variant, env_config, ppo_config
from umi_wbc.train.env import WbcEnv


def make_env(trajectories: str | Path, variant: Variant, num_envs: int, device: str, seed: int = 0,
             **env_overrides) -> WbcEnv:
    packed = TrajectorySet.load(trajectories).pack_torch(device)
    cfg = env_config(variant, num_envs=num_envs, seed=seed, **env_overrides)
    return WbcEnv(cfg, packed, device=device)


def export_controller(runner, env: WbcEnv, out_dir: Path, **provenance) -> Path:
    """TorchScript + ONNX of the actor (observation normaliser included) and the metadata the runtime checks."""
    out_dir.mkdir(parents=True, exist_ok=True)
    runner.export_policy_to_jit(str(out_dir), "controller.pt")
    try:
        runner.export_policy_to_onnx(str(out_dir), "controller.onnx")
        onnx_ok = True
    except Exception as exc:  # ONNX is a convenience for other runtimes; TorchScript is what umi_wbc loads
        print(f"ONNX export failed ({exc}); controller.pt is complete without it")
        onnx_ok = False
    meta = controller_metadata(
        env.layout, env.spec, policy_dt_s=env.dt, decimation=env.cfg.decimation,
        control_latency_s=env.cfg.control_latency_s, pose_latency_s=env.cfg.pose_latency_s,
        onnx=onnx_ok, **provenance)
    (out_dir / "controller.json").write_text(json.dumps(meta, indent=1))
    return out_dir


def _report_progress(runner, progress) -> None:
    """Call progress(done, total, tracking errors) after every iteration, from rsl-rl's own per-iteration log."""
    log = runner.logger.log

    def log_and_report(*args, **kwargs):
        log(*args, **kwargs)
        env = runner.env
        progress(kwargs["it"] + 1 - kwargs["start_it"], kwargs["total_it"] - kwargs["start_it"],
                 float(env.err_ema[0]), float(env.err_ema[1]))

    runner.logger.log = log_and_report


def train(trajectories: str | Path, out_dir: str | Path, variant: Variant = "ours", iterations: int = 1500,
          num_envs: int = 4096, device: str = "cuda:0", seed: int = 0, resume: str | Path | None = None,
          num_steps_per_env: int = 24, fast: bool = True, progress=None) -> dict:
    from rsl_rl.runners import OnPolicyRunner

    out_dir = Path(out_dir)
    env = make_env(trajectories, variant, num_envs, device, seed)
    train_cfg = ppo_config(num_steps_per_env=num_steps_per_env, max_iterations=iterations, fast=fast)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "config.json").write_text(json.dumps({
        "variant": variant, "trajectories": str(trajectories), "num_envs": num_envs, "seed": seed,
        "env": asdict(env.cfg), "ppo": train_cfg}, indent=1, default=str))
    runner = OnPolicyRunner(env, train_cfg, log_dir=str(out_dir), device=device)
    if progress is not None:
        _report_progress(runner, progress)
    if resume is not None:
        runner.load(str(resume))
    t0 = time.perf_counter()
    runner.learn(iterations, init_at_random_ep_len=resume is None)
    wall_s = time.perf_counter() - t0
    env_steps = iterations * num_steps_per_env * num_envs
    runner.save(str(out_dir / f"model_{runner.current_learning_iteration}.pt"))
    export_controller(runner, env, out_dir, variant=variant, iterations=runner.current_learning_iteration + 1,
                      trajectories=str(trajectories), env_steps=env_steps, train_wall_s=wall_s)
    result = {"out_dir": str(out_dir), "iterations": runner.current_learning_iteration + 1, "wall_s": wall_s,
              "env_steps": env_steps, "env_steps_per_s": env_steps / wall_s,
              "pos_err_m": float(env.err_ema[0]), "orn_err_rad": float(env.err_ema[1])}
    (out_dir / "train_result.json").write_text(json.dumps(result, indent=1))
    if torch.cuda.is_available():
        torch.cuda.synchronize()
    return result
