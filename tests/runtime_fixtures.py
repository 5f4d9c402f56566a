"""Services used by tests/test_service.py (imported by child processes with tests/ on PYTHONPATH)."""

from __future__ import annotations

import time

from umi_core import msgs
from umi_core.service import Service, ServiceConfig


class Pinger(Service):
    """Publishes an EEState at rate_hz; sleeps `busy_s` in every `slow_every`-th step to cause overruns."""

    class Config(ServiceConfig):
        rate_hz: float | None = 50.0
        busy_s: float = 0.0
        slow_every: int = 0
        gripper_width_m: float = 0.01

    def setup(self) -> None:
        self.pub = self.bus.publisher("ee/state")
        self.steps = 0

    def step(self, tick) -> None:
        self.steps += 1
        self.pub.publish(msgs.EEState(gripper_width_m=self.cfg.gripper_width_m))
        if self.cfg.slow_every and self.steps % self.cfg.slow_every == 0:
            time.sleep(self.cfg.busy_s)

    def metrics(self) -> dict[str, float]:
        return {"steps": self.steps}


class BadStream(Service):
    """Asks for a stream that does not exist: refused at start-up."""

    def setup(self) -> None:
        self.bus.publisher("joints/commands")
