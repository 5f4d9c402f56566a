"""Receive statistics: losses from sequence gaps per publisher, restarts, clock-corrected latency."""

from __future__ import annotations

import pytest

from umi_core.stats import StreamStatsTracker


def _feed(tracker, seqs, source="wbc", sent_ns=1_000, receive_ns=3_000, offset_ns=0):
    for seq in seqs:
        tracker.on_message(sent_ns, seq, ("robot", source), receive_ns, offset_ns)


def test_losses_are_counted_from_sequence_gaps_per_publisher():
    t = StreamStatsTracker("k")
    _feed(t, [1, 2, 3, 7, 8])  # 4, 5, 6 lost
    _feed(t, [1, 3], source="odom")  # another publisher, counted on its own: seq 2 lost
    assert t.snapshot().lost == 4
    _feed(t, [1, 2])  # the first publisher restarted: neither lost nor out of order
    snap = t.snapshot()
    assert (snap.received, snap.lost, snap.out_of_order) == (9, 4, 0)
    _feed(t, [2], source="odom")  # older than the last one seen
    assert t.snapshot().out_of_order == 1


def test_latency_is_corrected_by_the_sender_clock_offset_and_waits_for_it():
    t = StreamStatsTracker("k")
    # The sender's clock is 50 ms ahead of ours; the sample really took 2 ms.
    _feed(t, [1, 2, 3], sent_ns=1_050_000_000, receive_ns=1_002_000_000, offset_ns=50_000_000)
    _feed(t, [4], offset_ns=None)  # offset not known yet: counted, but no latency sample
    snap = t.snapshot()
    assert snap.received == 4 and snap.latency_samples == 3
    assert snap.latency_p50_ms == pytest.approx(2.0)
    assert snap.to_proto().latency_p50_ms == pytest.approx(2.0)
    assert StreamStatsTracker("empty").snapshot().to_proto().latency_p99_ms == -1.0
