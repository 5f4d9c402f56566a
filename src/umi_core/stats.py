"""Receive-side statistics of one stream: rate, latency percentiles, losses by sequence gaps, drops by reason."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from umi_core import msgs
from umi_core.clock import now_ns as now_wall_ns


@dataclass
class StatsSnapshot:
    key: str
    received: int
    rate_hz: float
    latency_p50_ms: float
    latency_p99_ms: float
    latency_mean_ms: float
    latency_samples: int
    lost: int
    out_of_order: int
    dropped: dict[str, int] = field(default_factory=dict)

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())

    def to_proto(self) -> msgs.StreamStats:
        # NaN (no latency sample yet) would make the status message non-finite: -1 says "unknown".
        return msgs.StreamStats(
            key=self.key, rate_hz=self.rate_hz,
            latency_p50_ms=self.latency_p50_ms if self.latency_samples else -1.0,
            latency_p99_ms=self.latency_p99_ms if self.latency_samples else -1.0,
            received=self.received, lost=self.lost, dropped=self.dropped_total,
        )


class StreamStatsTracker:
    """Fixed-size rings, no allocation per message; updated from the Zenoh callback thread.

    The rings are plain lists written without a lock: under the GIL each item store is atomic, and a
    snapshot (taken from another thread) only ever sees whole values; at worst it misses the newest one.
    """

    def __init__(self, key: str, window: int = 2048, rate_window_s: float = 2.0):
        self.key = key
        self._window = window
        self._latency_ns = [0] * window
        self._arrival_ns = [0] * window  # receive wall-clock times: the rate needs no second clock read
        self._n_latency = 0
        self._rate_window_s = rate_window_s
        self.received = 0
        self.lost = 0
        self.out_of_order = 0
        self.dropped: dict[str, int] = {}
        self._last_seq: dict[tuple[str, str], int] = {}

    def on_message(self, sent_ns: int, seq: int, publisher: tuple[str, str], receive_ns: int,
                   offset_ns: int | None) -> None:
        """Count one good message (its header's sent_ns and seq; publisher = (host, source));
        ``offset_ns`` = sender clock - our clock (None while unknown)."""
        # Kept to a few operations: this runs for every sample, in Zenoh's callback thread.
        n = self.received
        self.received = n + 1
        self._arrival_ns[n % self._window] = receive_ns
        if offset_ns is not None:
            # sent_ns is on the sender's clock: sender = local + offset, so local send time = sent - offset.
            n = self._n_latency
            self._latency_ns[n % self._window] = receive_ns - sent_ns + offset_ns
            self._n_latency = n + 1
        last = self._last_seq.get(publisher)
        if last is not None and seq != last + 1:
            if seq > last:
                self.lost += seq - last - 1
            elif seq != 1:  # seq 1 again = the publisher restarted
                self.out_of_order += 1
        self._last_seq[publisher] = seq

    def on_drop(self, reason: str) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + 1

    def snapshot(self) -> StatsSnapshot:
        now_ns = now_wall_ns()
        n_lat = min(self._n_latency, self._window)
        lat_ms = np.asarray(self._latency_ns[:n_lat], dtype=np.float64) / 1e6
        arrivals_s = (np.asarray(self._arrival_ns[: min(self.received, self._window)]) - now_ns) / 1e9
        recent = np.sort(arrivals_s[arrivals_s > -self._rate_window_s])
        snap = StatsSnapshot(
            key=self.key,
            received=self.received,
            rate_hz=0.0,
            latency_p50_ms=float(np.percentile(lat_ms, 50)) if n_lat else float("nan"),
            latency_p99_ms=float(np.percentile(lat_ms, 99)) if n_lat else float("nan"),
            latency_mean_ms=float(lat_ms.mean()) if n_lat else float("nan"),
            latency_samples=n_lat,
            lost=self.lost,
            out_of_order=self.out_of_order,
            dropped=dict(self.dropped),
        )
        if len(recent) >= 2 and recent[-1] > recent[0]:
            snap.rate_hz = float((len(recent) - 1) / (recent[-1] - recent[0]))
        return snap
