"""Receive-side statistics of one stream: rate, latency percentiles, losses by sequence gaps, drops by reason."""

from __future__ import annotations

import threading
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
    """Fixed-size rings, no allocation per message; updated from the Zenoh callback thread."""

    def __init__(self, key: str, window: int = 2048, rate_window_s: float = 2.0):
        self.key = key
        self._latency_ns = np.zeros(window, dtype=np.int64)
        self._arrival_s = np.zeros(window, dtype=np.float64)
        self._n_latency = 0
        self._n_arrival = 0
        self._rate_window_s = rate_window_s
        self.received = 0
        self.lost = 0
        self.out_of_order = 0
        self.dropped: dict[str, int] = {}
        self._last_seq: dict[tuple[str, str], int] = {}
        self._lock = threading.Lock()

    def on_message(self, header: msgs.Header, receive_ns: int, offset_ns: int | None) -> None:
        arrival = time.monotonic()
        with self._lock:
            self.received += 1
            self._arrival_s[self._n_arrival % len(self._arrival_s)] = arrival
            self._n_arrival += 1
            if offset_ns is not None and header.sent_ns:
                # sent_ns is on the sender's clock: sender = local + offset, so local send time = sent - offset.
                self._latency_ns[self._n_latency % len(self._latency_ns)] = receive_ns - (header.sent_ns - offset_ns)
                self._n_latency += 1
            publisher = (header.host, header.source)
            last = self._last_seq.get(publisher)
            if last is not None:
                if header.seq > last + 1:
                    self.lost += header.seq - last - 1
                elif header.seq <= last and header.seq != 1:
                    self.out_of_order += 1
            self._last_seq[publisher] = header.seq

    def on_drop(self, reason: str) -> None:
        with self._lock:
            self.dropped[reason] = self.dropped.get(reason, 0) + 1

    def snapshot(self) -> StatsSnapshot:
        now = time.monotonic()
        with self._lock:
            n_lat = min(self._n_latency, len(self._latency_ns))
            lat_ms = self._latency_ns[:n_lat].astype(np.float64) / 1e6
            n_arr = min(self._n_arrival, len(self._arrival_s))
            arrivals = self._arrival_s[:n_arr]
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
        with self._lock:
            self._n_latency = 0
            self._n_arrival = 0
