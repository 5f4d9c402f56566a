"""Receive-side statistics of one stream: rate, latency percentiles, losses by sequence gaps, drops by reason."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from umi_core import msgs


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
        self._arrival_s = [0.0] * window
        self._n_latency = 0
        self._n_arrival = 0
        self._rate_window_s = rate_window_s
        self.received = 0
        self.lost = 0
        self.out_of_order = 0
        self.dropped: dict[str, int] = {}
        self._last_seq: dict[tuple[str, str], int] = {}

    def on_message(self, header: msgs.Header, receive_ns: int, offset_ns: int | None) -> None:
        self.received += 1
        self._arrival_s[self._n_arrival % self._window] = time.monotonic()
        self._n_arrival += 1
        sent_ns = header.sent_ns
        if offset_ns is not None and sent_ns:
            # sent_ns is on the sender's clock: sender = local + offset, so local send time = sent - offset.
            self._latency_ns[self._n_latency % self._window] = receive_ns - (sent_ns - offset_ns)
            self._n_latency += 1
        publisher = (header.host, header.source)
        seq = header.seq
        last = self._last_seq.get(publisher)
        if last is not None:
            if seq > last + 1:
                self.lost += seq - last - 1
            elif seq <= last and seq != 1:  # seq 1 again = the publisher restarted
                self.out_of_order += 1
        self._last_seq[publisher] = seq

    def on_drop(self, reason: str) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + 1

    def snapshot(self) -> StatsSnapshot:
        now = time.monotonic()
        n_lat = min(self._n_latency, self._window)
        lat_ms = np.asarray(self._latency_ns[:n_lat], dtype=np.float64) / 1e6
        arrivals = np.asarray(self._arrival_s[: min(self._n_arrival, self._window)])
        recent = np.sort(arrivals[arrivals > now - self._rate_window_s])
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

    def reset_window(self) -> None:
        self._n_latency = 0
        self._n_arrival = 0
