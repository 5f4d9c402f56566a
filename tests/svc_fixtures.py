"""Tiny services for the launcher tests (``run: svc_fixtures:Ticker``; the tests put tests/ on PYTHONPATH)."""

from __future__ import annotations

import os
import time

from umi_core import msgs
from umi_core.compose import ComposeError
from umi_core.service import Service, ServiceConfig, Tick


class Ticker(Service):
    """Publishes an all-zero JointCommand every tick, like a small control loop."""

    class Config(ServiceConfig):
        rate_hz: float | None = 50.0

    def setup(self) -> None:
        self.pub = self.bus.publisher("joints/command")
        # What the launcher put in the environment, for the tests to check.
        seen = {v: os.environ.get(v, "") for v in ("UMI_HOST", "UMI_NETEM", "FIXTURE_GREETING")}
        self.log.info("ticker %s up at %g Hz with %s", self.name, self.cfg.rate_hz, seen)

    def step(self, tick: Tick) -> None:
        self.pub.publish(msgs.JointCommand())


class Crasher(Service):
    """Runs for ``crash_after_s`` and then raises (exit code 1 from umi_core.run)."""

    class Config(ServiceConfig):
        rate_hz: float | None = 20.0
        crash_after_s: float = 0.5

    def setup(self) -> None:
        self.started_s = time.monotonic()
        self.log.info("crasher %s up, crashing in %g s", self.name, self.cfg.crash_after_s)

    def step(self, tick: Tick) -> None:
        if time.monotonic() - self.started_s > self.cfg.crash_after_s:
            raise RuntimeError(f"{self.name} crashes on purpose")


class BadSetup(Service):
    """Finds its configuration unusable in setup(): exit code 78 (not restarted by the launcher)."""

    def setup(self) -> None:
        raise ComposeError(f"services.{self.name}.params: the device this fixture needs does not exist")
