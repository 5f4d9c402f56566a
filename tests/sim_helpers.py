"""A simulator service in its own process, reached over a test bus (tests/test_sim_*.py)."""

from __future__ import annotations

import subprocess

from helpers import start_service, terminate, wait_for

from umi_core import msgs
from umi_core.bus import Bus, QueryError, zenoh_config


class Sim:
    """A simulator process and a bus to reach it."""

    def __init__(self, tmp_path, params: str, robot: str = "lock", source: str = "test"):
        self.proc, self.port = start_service(tmp_path, "sim", "umi_sim.service:SimService", robot, params,
                                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        self.bus = Bus(zenoh_config(mode="peer", connect=[f"tcp/127.0.0.1:{self.port}"]), robot=robot, source=source)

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
