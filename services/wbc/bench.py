"""`umi bench wbc`: the WBC's compute per control step (shared observation + forward pass + clipping), one core.

``step_us`` is what the service runs (WbcRuntime.step: forward kinematics, the builder and the network as one call
on ONNX Runtime, or TorchScript without it); ``step_<backend>_us`` both backends timed side by side in one run;
``eager_obs_us`` and ``eager_forward_us`` the two parts called eagerly in torch, for comparison.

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
from umi_wbc.runtime import StepInput, WbcRuntime, onnxruntime_available, se3_np


def _same_shape_controller(spec) -> Controller:
    from umi_wbc.stack import actor_mlp

    layout = ObsLayout(spec.joint_names, spec.default_joint_pos_rad)
    net = actor_mlp(layout.dim, spec.n_joints)
    return Controller(torch.jit.script(net), layout, {})


def _pct(a_us: np.ndarray) -> dict[str, float]:
    return {"p50": float(np.percentile(a_us, 50)), "p99": float(np.percentile(a_us, 99))}


def run_wbc_compute_bench(steps: int = 3000, core: int | None = 0) -> dict:
    spec = load_spec()
    pinned = core is not None and hasattr(os, "sched_setaffinity")
    if pinned:
        cores = os.sched_getaffinity(0)
        os.sched_setaffinity(0, {core})
    try:
        return _time_steps(spec, steps, core)
    finally:
        if pinned:
            os.sched_setaffinity(0, cores)  # child processes (the stack part) inherit affinity


def _time_steps(spec, steps: int, core: int | None) -> dict:
    trained = (DEFAULT_CONTROLLER_DIR / "controller.json").exists()
    ctrl = load_controller(DEFAULT_CONTROLLER_DIR, spec) if trained else _same_shape_controller(spec)
    rt = WbcRuntime(ctrl, spec)  # what the service runs (ONNX Runtime when installed)
    runtimes = {rt.backend: rt}
    if onnxruntime_available():
        runtimes["torchscript"] = WbcRuntime(ctrl, spec, backend="torchscript")
    rng = np.random.default_rng(0)
    base = se3_np(np.eye(3), np.array([0.0, 0.0, 0.28]))
    tcp = rt.tcp_in_task(np.asarray(spec.default_joint_pos_rad), base)
    n_t = len(ctrl.layout.target_times_s)
    step_us = {b: np.empty(steps) for b in runtimes}
    obs_us, fwd_us = np.empty(steps), np.empty(steps)
    for k in range(steps + 200):  # 200 warm-up steps
        x = StepInput(q_rad=np.asarray(spec.default_joint_pos_rad) + rng.normal(0, 0.02, spec.n_joints),
                      dq_radps=rng.normal(0, 0.5, spec.n_joints), gyro_radps=rng.normal(0, 0.1, 3),
                      base_in_task=base, targets_in_task=np.repeat(tcp[None], n_t, axis=0))
        # The step as the service runs it (forward kinematics, inputs, one call of builder + network, clipping),
        # on each backend in turn: side by side under the same load ...
        for b, r in runtimes.items():
            t0 = time.perf_counter_ns()
            r.step(x)
            if k >= 200:
                step_us[b][k - 200] = (time.perf_counter_ns() - t0) / 1e3
        # ... and, for the breakdown, the two parts called eagerly in torch.
        t1 = time.perf_counter_ns()
        obs = rt.observation(x)
        t2 = time.perf_counter_ns()
        ctrl.act(obs)
        t3 = time.perf_counter_ns()
        if k >= 200:
            obs_us[k - 200], fwd_us[k - 200] = (t2 - t1) / 1e3, (t3 - t2) / 1e3
    out = {"controller": str(DEFAULT_CONTROLLER_DIR) if trained else "untrained, same architecture",
           "backend": rt.backend, "steps": steps, "core": core, "torch_threads": torch.get_num_threads(),
           "eager_obs_us": _pct(obs_us), "eager_forward_us": _pct(fwd_us),
           **{f"step_{b}_us": _pct(a) for b, a in step_us.items()},
           "step_us": _pct(step_us[rt.backend]),
           "compute_p50_ms": float(np.percentile(step_us[rt.backend], 50)) / 1e3,
           "compute_p99_ms": float(np.percentile(step_us[rt.backend], 99)) / 1e3}
    if len(step_us) == 2:
        out["onnx_over_torchscript_p50"] = out["step_onnx_us"]["p50"] / out["step_torchscript_us"]["p50"]
    return out


def run_wbc_stack_bench(seconds: float = 10.0) -> dict:
    """sim + odom + wbc processes on loopback, the WBC tracking a held target: the control path (a joint state
    published -> the command that answers it received, same host clock) and the WBC's period jitter (its status).
    The controller: the committed default, else the training architecture with a zero last layer."""
    import tempfile
    from pathlib import Path

    from umi_core import msgs
    from umi_core.clock import now_ns
    from umi_wbc.stack import WbcStack, zero_controller

    with tempfile.TemporaryDirectory() as tmp:
        trained = (DEFAULT_CONTROLLER_DIR / "controller.json").exists()
        ctrl = DEFAULT_CONTROLLER_DIR if trained else zero_controller(Path(tmp) / "ctrl")
        with WbcStack(Path(tmp), {"controller": str(ctrl), "stand_up_s": 0.5}) as s:
            sent: dict[int, int] = {}
            path_ms: list[float] = []
            ees: list[msgs.EEState] = []
            s.bus.subscriber("joints/state", lambda m: sent.__setitem__(m.header.stamp_ns, m.header.sent_ns))
            s.bus.subscriber("ee/state", ees.append)

            def on_command(m: msgs.JointCommand) -> None:
                received = now_ns()
                t = sent.get(m.header.stamp_ns)
                if t is not None and m.mode == msgs.JointCommand.MODE_POSITION:
                    path_ms.append((received - t) / 1e6)

            s.bus.subscriber("joints/command", on_command)
            _wait(lambda: s.metrics().get("mode") == 2.0 and ees, 120.0, "the WBC standing")
            hold = msgs.EETrajectory(policy_id="bench", generation=1)
            t0 = now_ns()
            for k in range(int(seconds + 5) + 1):
                w = hold.waypoints.add(time_ns=t0 + k * 1_000_000_000)
                w.tcp_in_task.CopyFrom(ees[-1].tcp_in_task)
            s.bus.publisher("ee/trajectory").publish(hold)
            _wait(lambda: s.metrics().get("mode") == 3.0, 10.0, "the WBC tracking")
            path_ms.clear()
            time.sleep(seconds)
            status = s.statuses["wbc"][-1]
            tracked = s.metrics().get("mode") == 3.0
    if not path_ms:
        raise RuntimeError("no command answering a joint state was received")
    a = np.asarray(path_ms)
    return {"controller": str(DEFAULT_CONTROLLER_DIR) if trained else "zero last layer, training architecture",
            "seconds": seconds, "commands": len(a), "tracking_throughout": tracked,
            "control_path_p50_ms": float(np.percentile(a, 50)), "control_path_p99_ms": float(np.percentile(a, 99)),
            "loop_rate_hz": status.loop_rate_hz, "jitter_p50_ms": status.period_jitter_p50_ms,
            "jitter_p99_ms": status.period_jitter_p99_ms}


def _wait(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise RuntimeError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(0.05)
