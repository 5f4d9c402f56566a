"""`umi bench wbc`: the WBC's compute per control step (shared observation + forward pass + clipping), one core.

``step_us`` is what the service runs (WbcRuntime.step: forward kinematics, the builder and the network traced into
one TorchScript call); ``eager_obs_us`` and ``eager_forward_us`` are the two parts called eagerly, for comparison.

The controller is the committed default when it exists; otherwise an untrained network of the training's
architecture (rsl-rl MLP 512-256-128, ELU; the weights do not change the time), and the result says so.
"""

from __future__ import annotations

import os
import time

import numpy as np
import torch

from umi_robots import load_spec
from umi_wbc.controller import DEFAULT_CONTROLLER_DIR, Controller, load_controller
from umi_wbc.obs import ObsLayout
from umi_wbc.runtime import StepInput, WbcRuntime, se3_np
from umi_wbc.train.config import ppo_config


def _same_shape_controller(spec) -> Controller:
    layout = ObsLayout(spec.joint_names, spec.default_joint_pos_rad)
    dims = [layout.dim, *ppo_config()["actor"]["hidden_dims"], spec.n_joints]
    layers: list[torch.nn.Module] = []
    for a, b in zip(dims[:-1], dims[1:], strict=True):
        layers += [torch.nn.Linear(a, b), torch.nn.ELU()]
    net = torch.jit.script(torch.nn.Sequential(*layers[:-1]).eval())
    return Controller(net, layout, {})


def _pct(a_us: np.ndarray) -> dict[str, float]:
    return {"p50": float(np.percentile(a_us, 50)), "p99": float(np.percentile(a_us, 99))}


def run_wbc_compute_bench(steps: int = 3000, core: int | None = 0) -> dict:
    spec = load_spec()
    if core is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {core})
    trained = (DEFAULT_CONTROLLER_DIR / "controller.json").exists()
    ctrl = load_controller(DEFAULT_CONTROLLER_DIR, spec) if trained else _same_shape_controller(spec)
    rt = WbcRuntime(ctrl, spec)
    rng = np.random.default_rng(0)
    base = se3_np(np.eye(3), np.array([0.0, 0.0, 0.28]))
    tcp = rt.tcp_in_task(np.asarray(spec.default_joint_pos_rad), base)
    n_t = len(ctrl.layout.target_times_s)
    obs_us, fwd_us, total_us = (np.empty(steps) for _ in range(3))
    for k in range(steps + 200):  # 200 warm-up steps
        x = StepInput(q_rad=np.asarray(spec.default_joint_pos_rad) + rng.normal(0, 0.02, spec.n_joints),
                      dq_radps=rng.normal(0, 0.5, spec.n_joints), gyro_radps=rng.normal(0, 0.1, 3),
                      base_in_task=base, targets_in_task=np.repeat(tcp[None], n_t, axis=0))
        # The step the service runs (inputs + one traced call of builder and network + clipping) ...
        t0 = time.perf_counter_ns()
        rt.step(x)
        t1 = time.perf_counter_ns()
        # ... and, for the breakdown, the same two parts called eagerly.
        obs = rt.observation(x)
        t2 = time.perf_counter_ns()
        ctrl.act(obs)
        t3 = time.perf_counter_ns()
        if k >= 200:
            i = k - 200
            total_us[i], obs_us[i], fwd_us[i] = (t1 - t0) / 1e3, (t2 - t1) / 1e3, (t3 - t2) / 1e3
    return {"controller": str(DEFAULT_CONTROLLER_DIR) if trained else "untrained, same architecture",
            "steps": steps, "core": core, "torch_threads": torch.get_num_threads(),
            "eager_obs_us": _pct(obs_us), "eager_forward_us": _pct(fwd_us), "step_us": _pct(total_us),
            "compute_p50_ms": float(np.percentile(total_us, 50)) / 1e3,
            "compute_p99_ms": float(np.percentile(total_us, 99)) / 1e3}
