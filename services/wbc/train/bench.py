"""Environment throughput against bare physics at the same world count, side by side in one run.

bare: the simulator's MuJoCo Warp backend stepping (PD kernel + physics); env: WbcEnv.step with random actions
(physics substeps, observations with noise, rewards, terminations, resets, perturbations); physics only: the env's
own physics graph on the worlds the env left. Physics steps per second of each, and the ratios (the issue's
target: env >= 50 % of bare); then the aten ops of a step (per torch phase) and the host waits among them
(count_ops; none is the goal); on a GPU last, the env again with its step graphs (capture_step_graphs).

    python -m umi_wbc.train.bench --envs 4096 --device cuda:0
"""

from __future__ import annotations

import sys
import time

import torch
from torch.utils._python_dispatch import TorchDispatchMode

from umi_sim.backend import make_backend
from umi_sim.model import RobotModel
from umi_traj.packed import PackedTrajectories
from umi_wbc.train.config import env_config
from umi_wbc.train.env import WbcEnv

_T0 = time.perf_counter()


def _phase(what: str) -> None:
    """Progress on stderr as it happens: a run cut short by a timeout still says how far it got."""
    print(f"[{time.perf_counter() - _T0:7.1f} s] {what}", file=sys.stderr, flush=True)


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def line_trajectories(device: str, count: int = 8, seconds: float = 10.0) -> PackedTrajectories:
    """A few slow sweeps in front of the robot: enough to exercise target lookup in a throughput measurement."""
    n = round(seconds / 0.005)
    t = torch.arange(n, device=device) * 0.005
    k = torch.arange(count, device=device).unsqueeze(-1)
    x, y, z = 0.1 * torch.sin(t + k), 0.1 * torch.cos(0.5 * t + k), 0.45 + 0.05 * torch.sin(t + 0 * k)
    pos = torch.stack((x, y, z), dim=-1)
    quat = torch.tensor([0.5, -0.5, 0.5, -0.5], device=device).expand(count, n, 4).contiguous()
    lengths = torch.full((count,), n, device=device)
    return PackedTrajectories(pos, quat, torch.full((count, n), 0.05, device=device), lengths,
                              (lengths - 1).float() * 0.005, 200.0)


def run(envs: int, device: str, seconds: float = 5.0, bare: bool = True, profile_steps: int = 0) -> dict[str, float]:
    decimation = 4
    out: dict[str, float] = {"envs": envs, "device": device}
    if bare:
        _phase(f"bare physics: building {envs} worlds")
        sim = make_backend("warp", RobotModel(), n_robots=envs, device=device)
        sim.step(2 * decimation)
        sim.host_arrays()
        _phase("bare physics: compiled and warm; timing")
        n_steps, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            sim.step(decimation * 10)
            n_steps += decimation * 10
        sim.host_arrays()
        out["bare_physics_steps_per_s"] = envs * n_steps / (time.perf_counter() - t0)
        _phase(f"bare physics: {out['bare_physics_steps_per_s']:.0f} steps/s")
        del sim

    _phase("env: building")
    env = WbcEnv(env_config(num_envs=envs), line_trajectories(device), device=device)
    gen = torch.Generator(device=device).manual_seed(0)
    for k in range(3):  # warm-up: kernels, the CUDA graph
        env.step(torch.randn(envs, env.num_actions, generator=gen, device=device) * 0.5)
        _sync(device)
        captured = env._physics_graph.graph is not None
        _phase(f"env: warm-up step {k + 1} done" + (" (physics graph captured)" if captured else ""))
    out["env_policy_steps_per_s"] = _policy_steps_per_s(env, gen, seconds)
    out["env_physics_steps_per_s"] = out["env_policy_steps_per_s"] * decimation
    _phase(f"env: {out['env_physics_steps_per_s']:.0f} physics steps/s")
    # The env's own physics graph alone, on the worlds the env left (fallen, pushed, randomised robots have more
    # contacts than the bare benchmark's standing ones): what the env's torch part costs, apart from physics.
    n_policy, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        env._physics()
        n_policy += 1
    _sync(device)
    out["env_physics_only_steps_per_s"] = envs * n_policy * decimation / (time.perf_counter() - t0)
    out["env_over_physics_only"] = out["env_physics_steps_per_s"] / out["env_physics_only_steps_per_s"]
    _phase(f"env physics graph alone: {out['env_physics_only_steps_per_s']:.0f} physics steps/s")
    if bare:
        out["env_over_bare"] = out["env_physics_steps_per_s"] / out["bare_physics_steps_per_s"]
    if profile_steps:
        out["profile"] = _profile(env, gen, profile_steps, device)
    counted = count_ops(env, [torch.randn(envs, env.num_actions, generator=gen, device=device) * 0.5
                              for _ in range(5)])
    waits = counted.pop("device_waits")
    out.update(counted, device_waits_per_step=len(waits) / 5)
    if device.startswith("cuda"):
        # The same env with its torch phases as CUDA graphs (WbcEnv.capture_step_graphs), after the eager
        # numbers above; a capture that fails is reported, not fatal: the eager numbers stand.
        try:
            env.capture_step_graphs()
            rate = _policy_steps_per_s(env, gen, seconds) * decimation
        except Exception as exc:
            out["step_graphs_error"] = f"{type(exc).__name__}: {exc}"
            _phase(f"env with step graphs: failed ({out['step_graphs_error']})")
        else:
            out["env_graphed_physics_steps_per_s"] = rate
            out["graphed_over_eager"] = rate / out["env_physics_steps_per_s"]
            if bare:
                out["env_graphed_over_bare"] = rate / out["bare_physics_steps_per_s"]
            _phase(f"env with step graphs: {rate:.0f} physics steps/s")
    return out


def _policy_steps_per_s(env: WbcEnv, gen: torch.Generator, seconds: float) -> float:
    """Env steps (all worlds) per second with random actions, for about ``seconds``."""
    device = str(env.device)
    n_policy, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        env.step(torch.randn(env.num_envs, env.num_actions, generator=gen, device=device) * 0.5)
        n_policy += 1
    _sync(device)
    return env.num_envs * n_policy / (time.perf_counter() - t0)


# The torch phases of WbcEnv.step, around its two Warp graphs (physics; step1).
TORCH_PHASES = ("_apply_action", "_after_physics", "_after_step1")
# Ops that make the host wait for the device: reading a value (a 0-d tensor as an index, int(), .item()), making
# a tensor from host data (torch.tensor, as_tensor: a host-to-device copy), and ops whose output size depends on
# the data (nonzero, masked_select; indexing with a boolean mask, below). lift_fresh also marks a Python number
# written into a tensor (t[i] = 1.0), which on a GPU is a fill, not a wait; the step writes none, so every
# lift_fresh counted here is worth a look.
WAITING_OPS = ("aten._local_scalar_dense", "aten.lift_fresh", "aten.nonzero", "aten.masked_select")
_INDEX_OPS = ("aten.index", "aten.index_put", "aten.index_put_")


def _waits(name: str, args: tuple) -> bool:
    if name in WAITING_OPS:
        return True
    if name in _INDEX_OPS:  # a boolean mask as an index: the device counts its True entries for the host
        return any(isinstance(i, torch.Tensor) and i.dtype == torch.bool
                   for a in args if isinstance(a, list | tuple) for i in a)
    return False


class OpCounter(TorchDispatchMode):
    """Within ``with OpCounter() as c:`` c.total counts the aten ops dispatched and c.waits names those that make
    the host wait for the device (_waits), on any device, a CPU included."""

    def __init__(self) -> None:
        super().__init__()
        self.total, self.waits = 0, []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.total += 1
        if _waits(func.overloadpacket._qualified_op_name.replace("::", "."), args):
            self.waits.append(str(func))
        return func(*args, **(kwargs or {}))


def count_ops(env: WbcEnv, actions: list[torch.Tensor]) -> dict:
    """The aten ops that env.step dispatches, per step on average and per torch phase, and every op that waits for
    the device (their names; none is the goal). A GPU step is bound by its kernel launches, and each wait stops
    the host from queueing work while the device runs: both are counted on any device, a CPU included."""
    phases = dict.fromkeys(TORCH_PHASES, 0)

    def counted(name):
        method = getattr(env, name)

        def run(*args, **kwargs):
            before = mode.total
            out = method(*args, **kwargs)
            phases[name] += mode.total - before
            return out
        return run

    for name in TORCH_PHASES:
        setattr(env, name, counted(name))  # instance attributes shadow the methods until deleted below
    try:
        with OpCounter() as mode:
            for a in actions:
                env.step(a)
    finally:
        for name in TORCH_PHASES:
            delattr(env, name)
    n = len(actions)
    return {"ops_per_step": mode.total / n, **{f"ops{name}": v / n for name, v in phases.items()},
            "device_waits": mode.waits}


def _profile(env: WbcEnv, gen: torch.Generator, steps: int, device: str) -> list[dict]:
    """Where an env step's time goes: torch.profiler over ``steps`` steps (CPU ops and, on CUDA, every kernel,
    Warp's included), the 25 largest by self time; also printed as a table on stderr."""
    from torch.profiler import ProfilerActivity, profile

    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if device.startswith("cuda") else [])
    with profile(activities=activities) as prof:
        for _ in range(steps):
            env.step(torch.randn(env.num_envs, env.num_actions, generator=gen, device=env.device) * 0.5)
        _sync(device)
    cuda = device.startswith("cuda")
    key = "self_device_time_total" if cuda else "self_cpu_time_total"
    print(prof.key_averages().table(sort_by=key, row_limit=25), file=sys.stderr, flush=True)
    rows = sorted(prof.key_averages(), key=lambda e: getattr(e, key), reverse=True)[:25]
    return [{"name": e.key, "calls": e.count, "self_cpu_us": e.self_cpu_time_total,
             "self_device_us": getattr(e, "self_device_time_total", 0.0)} for e in rows]


if __name__ == "__main__":
    import argparse
    import json

    parser = argparse.ArgumentParser(prog="python -m umi_wbc.train.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, default=4096)
    parser.add_argument("--device", default="cuda:0" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--no-bare", dest="bare", action="store_false", help="skip the bare-physics baseline")
    parser.add_argument("--profile", type=int, default=0, metavar="STEPS", help="profile this many env steps")
    args = parser.parse_args()
    print(json.dumps(run(args.envs, args.device, args.seconds, args.bare, args.profile)))
