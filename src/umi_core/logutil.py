"""Logging set-up shared by services and the CLI, and a logger that speaks at most once per interval per topic."""

from __future__ import annotations

import logging
import os
import re
import sys
import threading
import time


def setup_logging(level: str | None = None) -> None:
    level = (level or os.environ.get("UMI_LOG", "INFO")).upper()
    logging.basicConfig(
        level=level,
        stream=sys.stderr,
        format="%(asctime)s.%(msecs)03d %(levelname).1s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
        force=True,
    )


_NUMBER = re.compile(r"[-+]?\d+(?:\.\d+)?")


def alike(text: str) -> str:
    """``text`` with its numbers masked: the topic under which messages that differ only in their measurements
    (a trajectory refused "0.223 m from the TCP", then "0.219 m", at the policy's 10 Hz) are rate-limited together."""
    return _NUMBER.sub("#", text)


class RateLimitedLog:
    """Logs a warning per topic at most once per ``interval_s``; says how many were suppressed meanwhile."""

    def __init__(self, logger: logging.Logger, interval_s: float = 1.0):
        self._logger = logger
        self._interval_s = interval_s
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}
        self._lock = threading.Lock()

    def warning(self, topic: str, message: str, *args: object) -> None:
        now = time.monotonic()
        with self._lock:
            last = self._last.get(topic)
            if last is not None and now - last < self._interval_s:
                self._suppressed[topic] = self._suppressed.get(topic, 0) + 1
                return
            self._last[topic] = now
            suppressed = self._suppressed.pop(topic, 0)
        if suppressed:
            message += f" ({suppressed} more like this in the last {self._interval_s:g} s)"
        self._logger.warning(message, *args)
