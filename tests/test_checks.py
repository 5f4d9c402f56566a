"""The compiled byte-level functions of the bus hot path (umi_core._wire) give the Python reference's answers."""

from __future__ import annotations

import struct

import pytest
from helpers import overwritten
from hypothesis import given
from hypothesis import strategies as st

from umi_core import checks, msgs

PY = checks.PYTHON_WIRE


def test_the_compiled_hot_path_is_built():
    # `pip install -e .` (make venv) compiles it; optional in pyproject, so a failed build only shows here.
    assert checks.COMPILED, (
        "umi_core._wire was not built (no C compiler or Python headers when the venv was made?): "
        "install gcc and rerun `make venv`; the bus works without it, ~25 us slower per round trip"
    )


@given(st.binary(max_size=300), st.integers(0, 320), st.booleans())
def test_byte_scan_agrees_on_any_bytes(payload, start, doubles_only):
    assert checks.payload_may_be_non_finite(payload, start, doubles_only) == PY["payload_may_be_non_finite"](
        payload, start, doubles_only)
    assert checks.after_header(payload) == PY["after_header"](payload)
    assert checks.body_may_be_non_finite(payload, doubles_only) == PY["body_may_be_non_finite"](payload, doubles_only)


@given(st.binary(max_size=8), st.sampled_from([b"\x7f", b"\xff"]), st.integers(0x70, 0xFF), st.booleans())
def test_byte_scan_agrees_around_the_exponent_pattern(prefix, last, first, doubles_only):
    payload = prefix + bytes([first]) + last + struct.pack("<d", 1.5)
    for start in range(len(payload) + 1):
        assert checks.payload_may_be_non_finite(payload, start, doubles_only) == PY["payload_may_be_non_finite"](
            payload, start, doubles_only)


@given(st.integers(-(2**63), 2**63 - 1), st.integers(0, 2**64 - 1), st.text(max_size=40), st.text(max_size=40),
       st.integers(-(2**63), 2**63 - 1), st.lists(st.floats(allow_nan=False), max_size=18))
def test_header_read_from_the_wire_is_the_decoded_header(sent_ns, seq, source, host, stamp_ns, q):
    m = msgs.JointState()
    m.header.sent_ns, m.header.seq, m.header.source, m.header.host, m.header.stamp_ns = (
        sent_ns, seq, source, host, stamp_ns)
    m.position_rad.extend(q)
    payload = m.SerializeToString()
    expected = (sent_ns, seq, source, host) if checks.after_header(payload) else None  # long headers: not read
    assert checks.read_header(payload) == expected
    assert PY["read_header"](payload) == expected


def _joint_state_payload() -> bytes:
    m = msgs.JointState()
    m.header.sent_ns, m.header.seq, m.header.source, m.header.host = 1_765_000_000_000_000_000, 9, "gw", "robot"
    m.position_rad.extend([0.1] * 18)
    return m.SerializeToString()


@given(st.one_of(
    st.binary(max_size=200),
    # a joint state cut short and with bytes of its header overwritten: field numbers, varints, lengths, UTF-8
    st.tuples(st.integers(1, 200), st.lists(st.tuples(st.integers(0, 40), st.integers(0, 255)), max_size=4)).map(
        lambda cut: overwritten(_joint_state_payload()[: cut[0]], cut[1]))))
def test_header_read_never_invents_one(payload):
    # The compiled reader may know less than protobuf's decoder (then None: the caller reads the decoded
    # message), never something else.
    got = checks.read_header(payload)
    if got is not None:
        assert got == PY["read_header"](payload)


_FALLBACK_ROUND_TRIP = """
import math, time
import zenoh
from umi_core import checks, msgs
from umi_core.bus import NON_FINITE, Bus, zenoh_config
from helpers import free_port, sample_messages, wait_for
assert not checks.COMPILED
port = free_port()
with Bus(zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]), robot="fb", source="fb-pub", host="a") as pub_bus, \\
        Bus(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]), robot="fb", source="fb-sub", host="a") as sub_bus:
    sub = sub_bus.subscriber("joints/state")
    pub = pub_bus.publisher("joints/state")
    raw = pub_bus.session.declare_publisher("umi/fb/joints/state", encoding=zenoh.Encoding(pub.stream.encoding))
    good = sample_messages()["joints/state"]
    wait_for(lambda: pub.publish(good) and sub.latest is not None, 10.0, what="discovery")
    first = sub.stats.received
    bad = msgs.JointState()
    bad.CopyFrom(good)
    bad.position_rad[3] = math.nan
    for _ in range(20):
        assert pub.publish(good)
        raw.put(bad.SerializeToString())  # the publisher would refuse it: sent around it
        time.sleep(0.005)
    wait_for(lambda: sub.stats.received >= first + 20, 10.0, what="20 good joint states")
    snap = sub.stats.snapshot()
    assert snap.dropped.get(NON_FINITE) == 20, snap
    assert snap.lost == 0 and snap.latency_samples >= 20, snap
    assert sub.latest.header.seq == pub.seq and sub.latest.position_rad[3] == good.position_rad[3]
print("fallback ok")
"""


def test_the_bus_runs_on_the_python_fallback():
    # The GPU bundle's source tree, or a machine that could not compile: the same behaviour, in Python.
    import subprocess
    import sys
    from pathlib import Path

    from helpers import child_env

    out = subprocess.run([sys.executable, "-c", _FALLBACK_ROUND_TRIP], capture_output=True, text=True, timeout=60,
                         cwd=Path(__file__).parent, env=child_env(UMI_PURE_PYTHON="1"))
    assert out.returncode == 0 and "fallback ok" in out.stdout, out.stderr


@pytest.mark.parametrize("header", [
    b"\x00\x01\x18\x09",  # field number 0
    b"\x80\x80\x80\x80\x10\x01\x18\x09",  # field number 2**29, past the largest protobuf allows
    b'\x18\x09"\x02\xc5w"\x02gw',  # a source that is not UTF-8, then a valid one: the decoder refuses both
])
def test_header_read_refuses_what_the_decoder_refuses(header):
    payload = b"\x0a" + bytes([len(header)]) + header
    assert PY["read_header"](payload) is None
    assert checks.read_header(payload) is None
