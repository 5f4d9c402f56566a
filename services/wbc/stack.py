"""sim + odom + wbc (+ a policy) as separate processes on loopback, for benchmarks and tests.

The caller's own Zenoh session is the router the service processes meet at. ``zero_controller`` writes an
exported controller (real format: metadata + TorchScript) whose network outputs zeros, i.e. it holds the default
pose: the service's modes, safety and timing can be exercised before a controller is trained.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import torch

from umi_core import msgs
from umi_core.bench import free_port
from umi_core.bus import Bus, zenoh_config
from umi_core.launcher import terminate_child
from umi_robots import RobotSpec, load_spec
from umi_wbc.controller import controller_metadata
from umi_wbc.obs import ObsLayout
from umi_wbc.train.config import ppo_config

COMPOSE = """
name: wbcstack
robot: {robot}
network:
  hosts:
    local: {{mode: peer, connect: ["tcp/127.0.0.1:{port}"], listen: ["tcp/127.0.0.1:0"]}}
services:
  sim: {{host: local, run: "umi_sim.service:SimService", params: {{backend: mujoco, camera_rate_hz: {camera_hz}}},
         sched: {sched_sim}}}
  odom: {{host: local, run: "umi_odom.service:OdomService", params: {{source: sim, sim: {{latency_s: 0.01}}}}}}
  wbc: {{host: local, run: "umi_wbc.service:WbcService", params: {wbc}, sched: {sched_wbc}}}
{policies}"""
POLICY = '  {name}: {{host: local, run: "{run}", params: {params}}}\n'
REPLAY, DIFFUSION = "umi_policy.replay:ReplayPolicy", "umi_policy.server:PolicyServer"


def actor_mlp(in_dim: int, out_dim: int, hidden: tuple[int, ...] | None = None) -> torch.nn.Sequential:
    """An untrained network shaped like rsl-rl's actor (ELU MLP, linear output; hidden sizes: the training's)."""
    dims = [in_dim, *(hidden or ppo_config()["actor"]["hidden_dims"]), out_dim]
    layers: list[torch.nn.Module] = []
    for a, b in zip(dims[:-1], dims[1:], strict=True):
        layers += [torch.nn.Linear(a, b), torch.nn.ELU()]
    return torch.nn.Sequential(*layers[:-1]).eval()


def zero_controller(directory: Path, spec: RobotSpec | None = None, hidden: tuple[int, ...] | None = None) -> Path:
    """The training's actor architecture (ELU MLP) with a zero last layer: it costs what a trained one costs and
    always answers 0 (the default pose)."""
    spec = spec or load_spec()
    layout = ObsLayout(spec.joint_names, spec.default_joint_pos_rad)
    net = actor_mlp(layout.dim, spec.n_joints, hidden)
    torch.nn.init.zeros_(net[-1].weight)
    torch.nn.init.zeros_(net[-1].bias)
    directory.mkdir(parents=True, exist_ok=True)
    torch.jit.script(net).save(str(directory / "controller.pt"))
    meta = controller_metadata(layout, spec, policy_dt_s=0.02, decimation=4, control_latency_s=0.02,
                               pose_latency_s=0.01, onnx=False, note="zero last layer: holds the default pose")
    (directory / "controller.json").write_text(json.dumps(meta))
    return directory


class WbcStack:
    """``with WbcStack(dir, wbc_params, policy_params) as s:`` s.bus, s.procs (name -> Popen), s.statuses.

    ``policy_params``: one replay policy (service "policy"); ``policies``: several, by service name;
    ``policy_servers``: diffusion policy servers (umi_policy.server), by service name (= the name they announce)."""

    def __init__(self, work_dir: Path, wbc_params: dict, policy_params: dict | None = None, *,
                 policies: dict[str, dict] | None = None, policy_servers: dict[str, dict] | None = None,
                 sched: dict[str, dict] | None = None,
                 camera_rate_hz: float = 0.0):
        self.port = free_port()
        self.robot = f"w{self.port}"
        self.path = Path(work_dir) / f"stack-{self.port}.yaml"
        sched = sched or {}
        policies = {n: (REPLAY, p) for n, p in (policies or {}).items()}
        if policy_params is not None:
            policies["policy"] = (REPLAY, policy_params)
        policies |= {n: (DIFFUSION, p) for n, p in (policy_servers or {}).items()}
        self.path.write_text(COMPOSE.format(robot=self.robot, port=self.port, wbc=json.dumps(wbc_params),
                                            camera_hz=camera_rate_hz, sched_sim=json.dumps(sched.get("sim", {})),
                                            sched_wbc=json.dumps(sched.get("wbc", {})),
                                            policies="".join(POLICY.format(name=n, run=run, params=json.dumps(p))
                                                             for n, (run, p) in policies.items())))
        self.names = ["sim", "odom", "wbc", *policies]
        self.statuses: dict[str, list[msgs.ServiceStatus]] = {n: [] for n in self.names}
        self.logs: dict[str, str] = {}

    def __enter__(self) -> WbcStack:
        self.bus = Bus(zenoh_config(mode="router", listen=[f"tcp/127.0.0.1:{self.port}"]), robot=self.robot)
        env = {k: v for k, v in os.environ.items() if not k.startswith("UMI_")} | {"PYTHONUNBUFFERED": "1"}
        self.procs = {n: subprocess.Popen([sys.executable, "-m", "umi_core.run", str(self.path), n], env=env,
                                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
                      for n in self.names}
        for n in self.names:
            self.bus.subscriber("svc/status", self.statuses[n].append, name=n)
        return self

    def metrics(self, name: str = "wbc") -> dict[str, float]:
        st = self.statuses[name]
        return dict(st[-1].metrics) if st and st[-1].state == msgs.ServiceStatus.STATE_RUNNING else {}

    def __exit__(self, *exc) -> None:
        for p in self.procs.values():  # all at once: they stop in parallel
            if p.poll() is None:
                p.terminate()
        for n, p in self.procs.items():
            self.logs[n] = terminate_child(p)
        self.bus.close()
