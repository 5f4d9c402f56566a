"""Session-wide pytest set-up."""

from __future__ import annotations

import signal


def _terminate_as_interrupt(signum, frame):
    # Stacks started by tests put their services in sessions of their own (as `umi up` does), so a SIGTERM that
    # kills pytest outright (a CI timeout, `kill`) would leave them running. As an interrupt, pytest unwinds:
    # the launcher's own shutdown and the fixtures' teardowns stop what the tests started.
    raise KeyboardInterrupt(f"signal {signum}")


def pytest_configure(config):
    signal.signal(signal.SIGTERM, _terminate_as_interrupt)
