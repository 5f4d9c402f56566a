"""The typed layer over real Zenoh sessions in separate processes on loopback."""

from __future__ import annotations

import json
import math

import pytest
import zenoh
from helpers import (
    child_env,
    free_port,
    overwritten,
    sample_messages,
    start_peer,
    stop,
    stream_params,
    umi_cli,
    wait_for,
)
from hypothesis import given, settings
from hypothesis import strategies as st

from umi_core import msgs
from umi_core.bus import NON_FINITE, UNDECODABLE, WRONG_SCHEMA, Bus, zenoh_config
from umi_core.streams import STREAMS


def _connect(port: int, robot: str, host: str = "tester") -> Bus:
    return Bus(zenoh_config(mode="peer", connect=[f"tcp/127.0.0.1:{port}"]), robot=robot, source="test", host=host)


def _without_header(msg):
    copy = type(msg)()
    copy.CopyFrom(msg)
    if "header" in copy.DESCRIPTOR.fields_by_name:
        copy.ClearField("header")
    return copy


def test_round_trip_of_every_message_across_processes():
    port = free_port()
    peer = start_peer("samples", f"tcp/127.0.0.1:{port}", "r1")
    try:
        with _connect(port, "r1") as bus:
            subs = {name: bus.subscriber(name, **stream_params(name)) for name in STREAMS}
            wait_for(lambda: all(s.latest is not None for s in subs.values()), 15.0, what="one sample per stream")
            # wait() blocks until the next good message (the peer sends every 50 ms).
            assert subs["joints/state"].wait(5.0) is not None
            expected = sample_messages()
            for name, sub in subs.items():
                got = sub.latest
                assert type(got) is STREAMS[name].msg_type
                assert _without_header(got) == _without_header(expected[name]), name
                # The typed layer filled the header on the way out.
                assert got.header.seq >= 1 and got.header.sent_ns > 0 and got.header.source == "peer-samples"
                assert got.header.stamp_ns > 0
                snap = sub.stats.snapshot()
                assert snap.dropped_total == 0 and snap.lost == 0
    finally:
        stop(peer)


def test_wrong_schema_undecodable_and_non_finite_are_dropped_while_good_messages_flow():
    port = free_port()
    peer = start_peer("bad", f"tcp/127.0.0.1:{port}", "r2")
    seen: list[msgs.JointState] = []
    try:
        with _connect(port, "r2") as bus:
            sub = bus.subscriber("joints/state", callback=seen.append)
            wait_for(lambda: sub.stats.received >= 50, 20.0, what="50 good JointStates")
            snap = sub.stats.snapshot()
    finally:
        err = stop(peer)
    assert all(m.position_rad[17] == pytest.approx(1.7) for m in seen), "a bad message reached the callback"
    # Every kind of garbage is counted under its reason; good ones keep arriving (seq has no gaps).
    assert snap.dropped[WRONG_SCHEMA] >= 40  # odom/pose schema + text/plain
    assert snap.dropped[UNDECODABLE] >= 20
    assert snap.dropped[NON_FINITE] >= 40  # NaN and inf
    assert snap.lost == 0
    assert "Traceback" not in err, err


def test_publisher_refuses_wrong_type_and_non_finite():
    with Bus(zenoh_config(mode="peer", listen=[f"tcp/127.0.0.1:{free_port()}"]), robot="r3") as bus:
        pub = bus.publisher("joints/state")
        with pytest.raises(TypeError, match="carries umi.v1.JointState, not JointCommand"):
            pub.publish(msgs.JointCommand())
        bad = msgs.JointState()
        bad.effort_nm.append(math.inf)
        assert pub.publish(bad) is False
        assert pub.rejected == 1 and bus.rejected == 1
        assert pub.publish(sample_messages()["joints/state"]) is True


def test_unknown_stream_is_refused():
    with Bus(zenoh_config(mode="peer", listen=[f"tcp/127.0.0.1:{free_port()}"]), robot="r4") as bus:
        with pytest.raises(KeyError, match="unknown stream 'joints/states'.*joints/state"):
            bus.publisher("joints/states")
        with pytest.raises(KeyError, match="unknown stream"):
            bus.subscriber("nope")


def test_injected_delay_is_measured_by_umi_topic_delay():
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    peer = start_peer("rate", endpoint, "r5", "100", env=child_env(UMI_NETEM="umi/*/joints/state delay=20ms"))
    try:
        out = umi_cli("topic", "delay", "joints/state", "--robot", "r5", "--connect", endpoint, "--duration", "4",
                      "--json")
    finally:
        stop(peer)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["samples"] > 100
    assert 18.0 <= result["latency_p50_ms"] <= 22.0, result
    assert 18.0 <= result["latency_mean_ms"] <= 22.0, result


def test_injected_drop_shows_as_losses_and_hz_measures_rate():
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    peer = start_peer("rate", endpoint, "r6", "100",
                      env=child_env(UMI_NETEM="umi/r6/** drop=0.5", UMI_NETEM_SEED="1"))
    try:
        out = umi_cli("topic", "hz", "umi/r6/joints/state", "--connect", endpoint, "--duration", "4", "--json")
    finally:
        stop(peer)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    # Half the samples never leave the publisher: about 50 Hz arrive, and the seq gaps count the rest.
    assert 30.0 <= result["rate_hz"] <= 70.0, result
    assert 0.35 <= result["lost"] / (result["lost"] + result["received"]) <= 0.65, result


def test_clock_offset_between_hosts_is_estimated_and_corrects_latency():
    port = free_port()
    skew_ns = 50_000_000  # the "robot" host's clock runs 50 ms ahead
    peer = start_peer("rate", f"tcp/127.0.0.1:{port}", "r7", "100",
                      env=child_env(UMI_HOST="robot", UMI_CLOCK_SKEW_NS=str(skew_ns)))
    try:
        with _connect(port, "r7", host="desktop") as bus:
            sub = bus.subscriber("joints/state")
            wait_for(lambda: sub.stats.snapshot().latency_samples >= 100, 15.0, what="clock-corrected samples")
            estimate = bus.clock.known_offsets()["robot"]
            snap = sub.stats.snapshot()
            raw_latency_ms = (msgs_now() - sub.latest.header.sent_ns) / 1e6
    finally:
        stop(peer)
    assert abs(estimate.offset_ns - skew_ns) < 2_000_000, estimate
    assert estimate.rtt_ns < 20_000_000
    # Uncorrected, the message would seem to arrive ~50 ms before it was sent.
    assert raw_latency_ms < -25.0
    assert 0.0 <= snap.latency_p50_ms < 5.0, snap


def msgs_now() -> int:
    from umi_core.clock import now_ns

    return now_ns()


def test_umi_topic_list_and_echo_show_what_is_on_the_bus():
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    peer = start_peer("samples", endpoint, "r8")
    try:
        listed = umi_cli("topic", "list", "--connect", endpoint, "--duration", "1.5", "--json")
        echoed = umi_cli("topic", "echo", "ee/trajectory", "--robot", "r8", "--connect", endpoint, "-n", "2", "--json")
        text = umi_cli("topic", "echo", "umi/r8/joints/state", "--connect", endpoint, "-n", "1")
    finally:
        stop(peer)
    assert listed.returncode == 0, listed.stderr
    rows = {r["key"]: r for r in json.loads(listed.stdout)}
    assert rows["umi/r8/joints/state"]["stream"] == "joints/state"
    assert rows["umi/r8/joints/state"]["type"] == "umi.v1.JointState"
    assert rows["umi/policy/test/info"]["stream"] == "policy/info"
    assert rows["umi/r8/joints/state"]["rate_hz"] > 5.0
    assert echoed.returncode == 0, echoed.stderr
    lines = [json.loads(line) for line in echoed.stdout.splitlines()]
    assert len(lines) == 2 and lines[0]["policy_id"] == "replay" and len(lines[0]["waypoints"]) == 16
    assert text.returncode == 0 and "joint_order_crc32: 3735928559" in text.stdout, text.stdout


def test_unknown_stream_on_the_cli_is_one_sentence():
    out = umi_cli("topic", "hz", "joint/state", "--connect", f"tcp/127.0.0.1:{free_port()}")
    assert out.returncode == 2
    assert "neither a stream name" in out.stderr and out.stderr.count("\n") == 1, out.stderr


def test_bench_bus_prints_the_keys_of_the_issue():
    out = umi_cli("bench", "bus", "--json", "--rounds", "30", timeout_s=120)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    for key in ("typed_p50_us", "typed_p99_us", "raw_p50_us", "raw_p99_us", "ratio_p50", "protobuf_p50_us",
                "checked_p50_us"):
        assert result[key] > 0, key
    assert result["rounds_each"] == 30


class _FakeSample:
    """What a Zenoh subscriber callback receives, so that the fuzzing below feeds the callback directly."""

    def __init__(self, payload: bytes, encoding):
        self.payload = zenoh.ZBytes(payload)
        self.encoding = encoding


@pytest.fixture(scope="module")
def fuzz_sub():
    with Bus(zenoh_config(mode="peer", listen=[f"tcp/127.0.0.1:{free_port()}"]), robot="fz") as bus:
        yield bus.subscriber("joints/state", callback=lambda m: None)


def _valid_joint_state_payload() -> bytes:
    m = msgs.JointState()
    m.CopyFrom(sample_messages()["joints/state"])
    m.header.seq, m.header.sent_ns, m.header.source, m.header.host = 7, 1_765_000_000_000_000_000, "gw", "robot"
    return m.SerializeToString()


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.binary(max_size=700),
                 # positions mostly in the header (its first ~30 bytes): the compiled reader's input
                 st.lists(st.tuples(st.one_of(st.integers(0, 32), st.integers(0, 600)), st.integers(0, 255)),
                          min_size=1, max_size=4)))
def test_any_payload_is_counted_once_and_never_raises(fuzz_sub, garbage):
    # Random bytes, or a valid joint state with a few bytes overwritten: each sample is either received or
    # dropped under a reason, exactly once, and nothing escapes.
    if isinstance(garbage, list):
        garbage = overwritten(_valid_joint_state_payload(), garbage)
    stats = fuzz_sub.stats
    before = stats.received + sum(stats.dropped.values())
    fuzz_sub._on_sample(_FakeSample(garbage, fuzz_sub._encoding))
    assert stats.received + sum(stats.dropped.values()) == before + 1
    assert stats.dropped.get("callback_error", 0) == 0
    if fuzz_sub.latest is not None:
        assert all(math.isfinite(v) for v in fuzz_sub.latest.position_rad)
