"""Clocks and the clock-offset estimator between hosts.

Every ``*_ns`` time on the bus is the publisher's wall clock (ns since the UNIX epoch). Hosts disagree by
milliseconds or more, so each process answers NTP-style queries on ``umi/clock/<host>/<session>`` and estimates,
for every remote host it hears from, ``offset = remote clock - local clock`` from the exchange with the smallest
round trip (Cristian/NTP: the error is bounded by half that round trip).
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from dataclasses import dataclass

import zenoh

from umi_core import msgs
from umi_core.streams import CLOCK_QUERYABLE

log = logging.getLogger(__name__)

# Test hook: a process can pretend its host's wall clock is off by this much, to exercise the estimator on one
# machine. Never set in production.
SKEW_NS = int(os.environ.get("UMI_CLOCK_SKEW_NS", "0"))


def now_ns() -> int:
    """This host's wall clock, ns since the UNIX epoch: the clock of every stamp_ns / sent_ns we write."""
    return time.time_ns() + SKEW_NS


def default_host_id() -> str:
    """Host id used in headers and clock keys: $UMI_HOST (set by the launcher from the compose file) or hostname."""
    return os.environ.get("UMI_HOST") or socket.gethostname()


@dataclass(frozen=True)
class OffsetEstimate:
    offset_ns: int  # remote clock - local clock
    rtt_ns: int  # round trip of the exchange it came from; |error| <= rtt/2
    measured_mono_s: float


class ClockSync:
    """Answers clock queries for this host and estimates offsets to the other hosts on the bus."""

    def __init__(self, session: zenoh.Session, host: str, *, samples: int = 8, refresh_s: float = 10.0):
        self.host = host
        self._session = session
        self._samples = samples
        self._refresh_s = refresh_s
        self._estimates: dict[str, OffsetEstimate] = {}
        self._pending: set[str] = set()
        self._lock = threading.Lock()
        self._key = CLOCK_QUERYABLE.format(host=host, session=str(session.info.zid()))
        self._queryable = session.declare_queryable(self._key, self._on_query)

    def _on_query(self, query: zenoh.Query) -> None:
        receive_ns = now_ns()
        sample = msgs.ClockSample(host=self.host, receive_ns=receive_ns)
        sample.transmit_ns = now_ns()
        query.reply(self._key, sample.SerializeToString())

    def offset_ns(self, host: str) -> int | None:
        """Offset of ``host``'s clock to ours, or None while it is still being measured (never blocks)."""
        if host == self.host or not host:
            return 0
        est = self._estimates.get(host)
        stale = est is None or time.monotonic() - est.measured_mono_s > self._refresh_s
        if stale:
            with self._lock:
                if host not in self._pending:
                    self._pending.add(host)
                    threading.Thread(target=self._measure_async, args=(host,), daemon=True,
                                     name=f"clock-{host}").start()
        return None if est is None else est.offset_ns

    def estimate(self, host: str, timeout_s: float = 1.0) -> OffsetEstimate | None:
        """Measure the offset to ``host`` now (blocking); None if no process of that host answered."""
        best: OffsetEstimate | None = None
        selector = CLOCK_QUERYABLE.format(host=host, session="*")
        for _ in range(self._samples):
            t0 = now_ns()
            replies = self._session.get(selector, timeout=timeout_s)
            for reply in replies:
                t3 = now_ns()
                if reply.ok is None:
                    continue
                s = msgs.ClockSample()
                s.ParseFromString(reply.ok.payload.to_bytes())
                rtt = (t3 - t0) - (s.transmit_ns - s.receive_ns)
                offset = ((s.receive_ns - t0) + (s.transmit_ns - t3)) // 2
                if best is None or rtt < best.rtt_ns:
                    best = OffsetEstimate(offset, rtt, time.monotonic())
                break  # any process of that host shares its clock: the first answer is enough
        return best

    def _measure_async(self, host: str) -> None:
        try:
            est = self.estimate(host)
            if est is not None:
                self._estimates[host] = est
                log.debug("clock offset to %s: %.3f ms (rtt %.3f ms)", host, est.offset_ns / 1e6, est.rtt_ns / 1e6)
        except Exception as exc:  # a session closing under us ends the measurement, nothing more
            log.debug("clock estimate for %s failed: %s", host, exc)
        finally:
            with self._lock:
                self._pending.discard(host)

    def known_offsets(self) -> dict[str, OffsetEstimate]:
        return dict(self._estimates)

    def close(self) -> None:
        try:
            self._queryable.undeclare()
        except Exception:
            pass
