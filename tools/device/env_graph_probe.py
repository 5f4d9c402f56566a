"""Issue 4's environment throughput on the GPU machine: WbcEnv's step graphs (`capture_step_graphs`: its torch
phases as CUDA graphs around its two Warp graphs) checked against the plain step and timed beside it in
alternating rounds.

    python tools/device/env_graph_probe.py --envs 4096 --seconds 5

Checked first: two envs with one trajectory and no randomisation (so that a reset draws nothing that matters),
reset alike, stepped with the same actions, eager and graphed: the largest differences of the clean
observation and the reward until the first episode ends (two eager envs, one with another seed and four
steps of history, agree after that reset to 4e-6 and 3e-8 over 50 steps on the CPU VM: the solver's warm start
is not reset). Writes $OUT/env_graph_probe.json.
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
    graphed_env.capture_step_graphs()
    graphed = graphed_env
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
    graphed_env.capture_step_graphs()
    graphed = graphed_env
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
