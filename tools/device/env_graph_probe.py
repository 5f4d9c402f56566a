"""Issue 4's environment throughput on the GPU machine: the WBC env's torch phases as CUDA graphs around its two
Warp graphs, checked against the plain step and timed beside it in alternating rounds.

    python tools/device/env_graph_probe.py --envs 4096 --seconds 5

A step of services/wbc/train/env.py is five phases: _apply_action (torch), _physics (a Warp graph), _after_physics
(torch: rewards, terminations, curriculum, perturbations, resets), _step1 (a Warp graph) and _after_step1 (torch:
the TCP record of reset envs, observations). Warp cannot launch its graphs on a stream being captured (its docs),
so each torch phase becomes a torch CUDA graph of its own, replayed between the Warp launches on the one stream
that torch and Warp share. The env updates its state in place (tests/test_wbc_train.py pins that), so the graphs
read and write the env's own tensors; what a phase allocates (rewards, dones, observations, the log) lives in the
graphs' pool and is overwritten by the next replay, so the step returns copies (rsl-rl holds references across a
step). The env's own torch.Generator is registered with each graph so that its draws advance on every replay.

Checked first: two envs with one trajectory and no randomisation (so that a reset draws nothing that matters),
reset alike, stepped with the same actions, eager and graphed: the largest differences of the clean
observation and the reward until the first episode ends (two eager envs, one with another seed and four
steps of history, agree after that reset to 4e-6 and 3e-8 over 50 steps on the CPU VM: the solver's warm start
is not reset). Writes $OUT/env_graph_probe.json. Not product code:
if the graphs work and pay, they move into WbcEnv.
"""

from __future__ import annotations

import argparse
import json
import os
import time
import traceback
from pathlib import Path

import torch

_T0 = time.perf_counter()
_LOG: Path | None = None


def stage(what: str) -> None:
    """Progress to stdout and $OUT/env_graph_probe_log.txt, so a call cut off at its limit still says where."""
    line = f"[{time.perf_counter() - _T0:7.1f} s] {what}"
    print(line, flush=True)
    if _LOG is not None:
        with _LOG.open("a") as f:
            f.write(line + "\n")


class GraphedStep:
    """env.step as three torch CUDA graphs around the env's Warp graphs (CUDA only)."""

    def __init__(self, env, warmup_steps: int = 3):
        self.env = env
        self.actions = torch.zeros(env.num_envs, env.num_actions, device=env.device)
        for _ in range(warmup_steps):  # kernels compiled, Warp's graphs captured, the allocator warm
            env.step(self.actions)
        torch.cuda.synchronize()
        stream = torch.cuda.current_stream()  # Warp's stream: the env made it torch's current one
        self.graphs = [torch.cuda.CUDAGraph() for _ in range(3)]
        for g in self.graphs:
            g.register_generator_state(env._gen)
        pool = torch.cuda.graph_pool_handle()
        # Capturing records without running: the physics and step1 in between run once on unchanged inputs.
        with torch.cuda.graph(self.graphs[0], pool=pool, stream=stream):
            env._apply_action(self.actions)
        env._physics()
        with torch.cuda.graph(self.graphs[1], pool=pool, stream=stream):
            self.out = env._after_physics()
        env._step1()
        with torch.cuda.graph(self.graphs[2], pool=pool, stream=stream):
            env._after_step1(self.out[1])
        self.obs = env._obs

    def step(self, actions: torch.Tensor):
        env, (g_action, g_after, g_obs) = self.env, self.graphs
        self.actions.copy_(actions)
        g_action.replay()
        env._physics()
        g_after.replay()
        env._step1()
        g_obs.replay()
        # Copies out of the graphs' pool: the next replay overwrites it, and rsl-rl keeps references (PPO.act
        # holds the observation it acted on until process_env_step stores it, after the next env.step; the
        # logger keeps each step's log values until it writes a line). Timed with the rest: a real cost.
        reward, dones, time_out, log = self.out
        values = torch.stack(list(log.values()))
        log_out = dict(zip(log, values.unbind(), strict=True))
        obs = self.obs.clone()
        return obs, reward.clone(), dones.clone(), {"time_outs": time_out.clone(), "log": log_out}


def make_env(envs: int, randomise: bool):
    from umi_traj.generators import generate
    from umi_wbc.train.config import env_config
    from umi_wbc.train.env import WbcEnv

    cfg = env_config(num_envs=envs, seed=0)
    cfg.randomisation.enabled = randomise
    return WbcEnv(cfg, generate("toss", count=1, seed=0).pack_torch("cuda:0"), device="cuda:0")


def same_start(*envs) -> None:
    for env in envs:
        env.reset_all()
        env.set_curriculum_state({"sigma_level": [0, 0], "err_ema": [1.0, 1.0]})
    torch.cuda.synchronize()


def check(envs: int, steps: int) -> dict:
    stage(f"check: two envs of {envs} worlds")
    eager, graphed_env = make_env(envs, randomise=False), make_env(envs, randomise=False)
    stage("check: capturing")
    graphed = GraphedStep(graphed_env)
    stage("check: stepping both")
    same_start(eager, graphed_env)
    dim = eager.layout.dim
    gen = torch.Generator(device="cuda:0").manual_seed(1)
    obs_diff = reward_diff = 0.0
    compared = 0
    for _ in range(steps):
        a = torch.randn(envs, eager.num_actions, generator=gen, device="cuda:0") * 0.5
        o1, r1, d1, _ = eager.step(a)
        o2, r2, d2, _ = graphed.step(a)
        obs_diff = max(obs_diff, float((o1["critic"][:, :dim] - o2["critic"][:, :dim]).abs().max()))
        reward_diff = max(reward_diff, float((r1 - r2).abs().max()))
        compared += 1
        if bool(d1.any()) or bool(d2.any()):
            break
    return {"steps_compared": compared, "clean_obs_max_abs": obs_diff, "reward_max_abs": reward_diff}


def throughput(envs: int, seconds: float, rounds: int) -> dict:
    stage(f"throughput: two envs of {envs} worlds")
    eager, graphed_env = make_env(envs, randomise=True), make_env(envs, randomise=True)
    stage("throughput: capturing")
    graphed = GraphedStep(graphed_env)
    stage("throughput: timing")
    zero = torch.zeros(envs, eager.num_actions, device="cuda:0")
    for _ in range(3):
        eager.step(zero)
    torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(10):  # how many steps make a round of seconds / rounds
        eager.step(zero)
    torch.cuda.synchronize()
    steps_per_round = max(5, int(seconds / rounds / ((time.perf_counter() - t0) / 10)))
    gen = torch.Generator(device="cuda:0").manual_seed(2)
    walls = {"eager": 0.0, "graphed": 0.0}
    counts = {"eager": 0, "graphed": 0}
    for _ in range(rounds):  # alternating: both see the same machine state
        for name, step in (("eager", eager.step), ("graphed", graphed.step)):
            torch.cuda.synchronize()
            t0 = time.perf_counter()
            for _ in range(steps_per_round):
                step(torch.randn(envs, eager.num_actions, generator=gen, device="cuda:0") * 0.5)
            torch.cuda.synchronize()
            walls[name] += time.perf_counter() - t0
            counts[name] += steps_per_round
    dec = eager.cfg.decimation
    out = {f"{k}_physics_steps_per_s": envs * counts[k] * dec / walls[k] for k in walls}
    out["graphed_over_eager"] = out["graphed_physics_steps_per_s"] / out["eager_physics_steps_per_s"]
    out["policy_steps_each"] = counts["eager"]
    return out


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--envs", type=int, default=4096)
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--rounds", type=int, default=10)
    p.add_argument("--check-steps", type=int, default=50)
    p.add_argument("--check-envs", type=int, default=2)
    args = p.parse_args()
    out_dir = Path(os.environ.get("OUT", "/tmp/out"))
    out_dir.mkdir(parents=True, exist_ok=True)
    _LOG = out_dir / "env_graph_probe_log.txt"
    result: dict = {"command": f"python tools/device/env_graph_probe.py --envs {args.envs} --seconds {args.seconds}",
                    "gpu": torch.cuda.get_device_name(), "torch": torch.__version__}
    for part, run in (("check", lambda: check(args.check_envs, args.check_steps)),
                      ("throughput", lambda: throughput(args.envs, args.seconds, args.rounds))):
        try:
            result[part] = run()
        except Exception as exc:  # the other part still runs; the error is the finding
            result[part] = {"error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()[-3000:]}
        print(part, json.dumps(result[part])[:3000], flush=True)
        (out_dir / "env_graph_probe.json").write_text(json.dumps(result, indent=1))
