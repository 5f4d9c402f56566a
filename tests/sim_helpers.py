"""A simulator service in its own process, reached over a test bus (tests/test_sim_*.py)."""

from __future__ import annotations

import subprocess
import sys

from helpers import REPO_ROOT, child_env, free_port, terminate, wait_for

from umi_core import msgs
from umi_core.bus import Bus, QueryError, zenoh_config

COMPOSE = """
name: simtest
robot: {robot}
network:
  hosts:
    local: {{mode: peer, listen: ["tcp/127.0.0.1:{port}"]}}
services:
  sim:
    host: local
    run: umi_sim.service:SimService
    params: {params}
"""


class Sim:
    """A simulator process and a bus to reach it."""

    def __init__(self, tmp_path, params: str, robot: str = "lock", source: str = "test"):
        self.port = port = free_port()
        path = tmp_path / f"sim-{port}.yaml"
        path.write_text(COMPOSE.format(robot=robot, port=port, params=params))
        self.proc = subprocess.Popen([sys.executable, "-m", "umi_core.run", str(path), "sim"], cwd=REPO_ROOT,
                                     env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.bus = Bus(zenoh_config(mode="peer", connect=[f"tcp/127.0.0.1:{port}"]), robot=robot, source=source)

    def step(self, n: int, robot: str | None = None) -> msgs.SimClock:
        return self.bus.call("sim/step", msgs.SimStepRequest(steps=n), timeout_s=60.0,
                             **({"robot": robot} if robot else {}))

    def perturb(self, p: msgs.SimPerturbation, robot: str | None = None) -> msgs.SimPerturbationReply:
        return self.bus.call("sim/perturb", p, timeout_s=10.0, **({"robot": robot} if robot else {}))

    def wait_ready(self, robot: str | None = None) -> None:
        def answered():
            try:
                return self.step(1, robot)
            except QueryError:
                return None
        wait_for(answered, 120.0, interval_s=0.5, what="the simulator answering sim/step")

    def close(self) -> str:
        self.bus.close()
        return terminate(self.proc)
