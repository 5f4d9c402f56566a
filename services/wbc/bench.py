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
from pathlib import Path

import numpy as np
import torch
import yaml

from umi_core.compose import SIM_COMPOSE
from umi_robots import load_spec
from umi_traj.rotations import se3_np
from umi_wbc.controller import DEFAULT_CONTROLLER_DIR, Controller, load_controller
from umi_wbc.obs import ObsLayout
from umi_wbc.runtime import StepInput, WbcRuntime, onnxruntime_available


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
    rows: dict[str, list[float]] = {b: [] for b in runtimes} | {"obs": [], "fwd": []}
    block = 100  # each way runs blocks of consecutive steps, in turn: side by side, each with its own warm cache

    def inputs() -> StepInput:
        return StepInput(q_rad=np.asarray(spec.default_joint_pos_rad) + rng.normal(0, 0.02, spec.n_joints),
                         dq_radps=rng.normal(0, 0.5, spec.n_joints), gyro_radps=rng.normal(0, 0.1, 3),
                         base_in_task=base, targets_in_task=np.repeat(tcp[None], n_t, axis=0))

    for k in range(-2, -(-steps // block)):  # two warm-up rounds
        for b, r in runtimes.items():
            # The step as the service runs it: forward kinematics, inputs, one call of builder + network, clipping.
            for _ in range(block):
                x = inputs()
                t0 = time.perf_counter_ns()
                r.step(x)
                if k >= 0:
                    rows[b].append((time.perf_counter_ns() - t0) / 1e3)
        for _ in range(block):  # the breakdown: the two parts called eagerly in torch
            x = inputs()
            t1 = time.perf_counter_ns()
            obs = rt.observation(x)
            t2 = time.perf_counter_ns()
            ctrl.act(obs)
            t3 = time.perf_counter_ns()
            if k >= 0:
                rows["obs"].append((t2 - t1) / 1e3)
                rows["fwd"].append((t3 - t2) / 1e3)
    step_us = {b: np.asarray(rows[b]) for b in runtimes}
    obs_us, fwd_us = np.asarray(rows["obs"]), np.asarray(rows["fwd"])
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


# The two ways the stack bench runs a composition, one after the other: every process time-sharing the cores
# (the OS default), and the control loop and what feeds it at the SCHED_FIFO priorities compose/sim.yaml gives
# them (wbc, sim, odom); CPU affinities the compose file gives (sched: cpus) apply to both.
def realtime_priorities() -> dict[str, int]:
    return {name: svc["sched"]["realtime_priority"]
            for name, svc in yaml.safe_load(SIM_COMPOSE.read_text())["services"].items()
            if (svc.get("sched") or {}).get("realtime_priority")}


def _sched_variant(realtime: bool):
    priorities = realtime_priorities() if realtime else {}

    def edit(doc: dict) -> None:
        for name, svc in doc["services"].items():
            sched = {k: v for k, v in (svc.pop("sched", None) or {}).items() if k != "realtime_priority"}
            if name in priorities:
                sched["realtime_priority"] = priorities[name]
            if sched:  # the compose file's CPU affinities (cpus:) stay in both runs: only the policy differs
                svc["sched"] = sched
    return edit


def run_wbc_stack_bench(seconds: float = 10.0, compose: str | Path = SIM_COMPOSE,
                        overrides: list[str] | None = None) -> dict:
    """The whole sim stack (compose/sim.yaml: sim with its camera, odom, wbc, replay policy, recorder) tracking a
    toss for ``seconds``, twice: time-sharing, then with the WBC and the simulator at real-time priority. Per run:
    the control path (a joint state's send -> the command answering it received, one host clock) and the WBC's
    50 Hz period jitter (its status), from umi_wbc.simloop. ``overrides``: compose overrides for both runs (e.g.
    ``sim.camera_rate_hz=0`` on a machine that cannot render)."""
    import os
    import tempfile

    from umi_core.launcher import STATE_DIR_ENV
    from umi_wbc.simloop import isolated_copy, run_episode

    out: dict = {"compose": str(compose), "seconds": seconds, "overrides": list(overrides or [])}
    with tempfile.TemporaryDirectory() as tmp:
        saved = os.environ.get(STATE_DIR_ENV)
        os.environ[STATE_DIR_ENV] = str(Path(tmp) / "state")
        try:
            for name, realtime in (("timesharing", False), ("realtime", True)):
                path = isolated_copy(compose, Path(tmp) / name, _sched_variant(realtime))
                ep = run_episode(path, Path(tmp) / name, timeout_s=seconds + 60.0,
                                 overrides=[f"policy.generate.duration_s={seconds:g}", *(overrides or [])]).summary
                if not ep["tracking_started"]:
                    raise RuntimeError(f"the WBC never tracked ({name}): {ep['events']}")
                out[name] = {k: ep.get(k) for k in ("control_path_p50_ms", "control_path_p99_ms",
                                                    "wbc_side_p50_ms", "wbc_side_p99_ms", "observer_path_p50_ms",
                                                    "observer_path_p99_ms", "jitter_p99_ms", "pos_err_cm", "fell")}
                # The WBC's own step time while it ran in the stack (its status): paced at 50 Hz, caches cold.
                out[name]["in_stack_step_p50_us"] = ep["wbc"].get("step_p50_us", float("nan"))
                out[name]["in_stack_step_p99_us"] = ep["wbc"].get("step_p99_us", float("nan"))
                # The WBC side's parts (its status): the state's delivery, the trigger's wake-up, the step's
                # work until the command is sent (the controller's compute is part of it).
                for part in ("state_delivery", "wake", "to_send"):
                    for q in ("p50", "p99"):
                        out[name][f"{part}_{q}_us"] = ep["wbc"].get(f"{part}_{q}_us", float("nan"))
                # Python's garbage collector in the WBC since its setup: a collection pauses the control loop.
                for key in ("gc_collections", "gc_pause_max_ms"):
                    out[name][f"wbc_{key}"] = ep["wbc"].get(key, float("nan"))
                out[name]["sched_problems"] = [e for e in ep["events"] if "not applied" in e]
        finally:
            if saved is None:
                os.environ.pop(STATE_DIR_ENV, None)
            else:
                os.environ[STATE_DIR_ENV] = saved
    best = "realtime" if out["realtime"]["control_path_p99_ms"] < out["timesharing"]["control_path_p99_ms"] else \
        "timesharing"
    out["realtime_over_timesharing_path_p99"] = (out["realtime"]["control_path_p99_ms"]
                                                 / out["timesharing"]["control_path_p99_ms"])
    # The keys: the stack as compose/sim.yaml runs it (with its sched: entries).
    composed = "realtime" if _has_realtime(compose) else "timesharing"
    out.update(composed=composed, best=best, control_path_p99_ms=out[composed]["control_path_p99_ms"],
               control_path_p50_ms=out[composed]["control_path_p50_ms"], jitter_p99_ms=out[composed]["jitter_p99_ms"])
    return out


def _has_realtime(compose) -> bool:
    import yaml

    doc = yaml.safe_load(Path(compose).read_text())
    return any((svc.get("sched") or {}).get("realtime_priority") for svc in doc["services"].values())


def _wait(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise RuntimeError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(0.05)
