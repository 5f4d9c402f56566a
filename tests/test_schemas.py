"""proto/ and the committed generated code; the registry; the finiteness checks."""

from __future__ import annotations

import math
import struct

import pytest
from helpers import REPO_ROOT, sample_messages
from hypothesis import given
from hypothesis import strategies as st

from umi_core import msgs, protogen, streams
from umi_core.checks import after_header, is_finite, is_finite_wire, payload_may_be_non_finite


def test_generated_code_matches_proto(tmp_path):
    written = protogen.generate(tmp_path)
    assert written, "no .proto files found"
    for path in written:
        committed = REPO_ROOT / "src" / path.relative_to(tmp_path)
        assert committed.exists(), f"{committed} is not committed: run `make proto`"
        assert committed.read_bytes() == path.read_bytes(), f"{committed} drifted from proto/: run `make proto`"
    generated = {p.relative_to(tmp_path) for p in written}
    stale = {p.relative_to(REPO_ROOT / "src") for p in (REPO_ROOT / "src" / "umi_msgs").rglob("*_pb2.py*")}
    assert stale <= generated, f"generated files without a .proto: {stale - generated}"


def test_every_stream_message_has_a_header_and_a_documented_key():
    for name, s in streams.STREAMS.items():
        assert "header" in s.msg_type.DESCRIPTOR.fields_by_name, name
        assert s.key_template.startswith("umi/") and s.schema.startswith("umi.v1.")
        assert s.key_template.count("{robot}") <= 1 and s.doc
    assert set(sample_messages()) == set(streams.STREAMS)


def test_key_templates_resolve_both_ways():
    js = streams.stream("joints/state")
    assert js.key(robot="go2") == "umi/go2/joints/state"
    assert streams.stream_for_key("umi/go2/joints/state") is js
    assert streams.stream_for_key("umi/go2/svc/wbc/status").name == "svc/status"
    assert streams.stream_for_key("umi/policy/cup/info").name == "policy/info"
    assert streams.stream_for_key("umi/go2/unknown") is None
    assert streams.resolve_key("joints/state", "*") == ("umi/*/joints/state", js)
    with pytest.raises(ValueError, match="needs name"):
        streams.stream("svc/status").key(robot="go2")
    with pytest.raises(streams.UnknownStreamError, match="neither a stream name"):
        streams.resolve_key("joint/state", "go2")


def test_schema_of_encoding():
    assert streams.schema_of_encoding("application/protobuf;umi.v1.JointState") == "umi.v1.JointState"
    assert streams.schema_of_encoding("text/plain") is None
    assert streams.message_type_for_schema("umi.v1.EETrajectory") is msgs.EETrajectory


floats = st.floats(allow_nan=True, allow_infinity=True)


@given(st.lists(floats, max_size=18), st.lists(floats, max_size=18), floats, floats, st.integers(0, 2**63 - 1))
def test_wire_prefilter_never_misses_a_non_finite_value(q, tau, gyro, gripper, stamp_ns):
    m = msgs.JointState(gripper_width_m=gripper)
    m.position_rad.extend(q)
    m.effort_nm.extend(tau)
    m.imu.angular_velocity_radps.x = gyro
    m.header.stamp_ns = stamp_ns
    m.header.source = "wbc"  # the header is always present on the wire, as the typed layer sends it
    payload = m.SerializeToString()
    finite = all(math.isfinite(v) for v in [*q, *tau, gyro, gripper])
    assert is_finite(m) == finite
    assert is_finite_wire(m, payload) == finite
    # Skipping the header (no floats in it) must not hide anything either.
    start = after_header(payload)
    assert start == (2 + payload[1] if m.HasField("header") else 0)
    assert is_finite_wire(m, payload, skip_header=True) == finite
    if not finite:
        assert payload_may_be_non_finite(payload, start, doubles_only=True)


@given(st.floats(width=32, allow_nan=True, allow_infinity=True), st.floats(allow_nan=True, allow_infinity=True))
def test_byte_patterns_cover_float32_and_float64(f32, f64):
    # The float32 pattern is looser than the double one and must catch both widths at any alignment.
    for prefix in (b"", b"\x01", b"\x01\x02\x03"):
        as_f32, as_f64 = prefix + struct.pack("<f", f32), prefix + struct.pack("<d", f64)
        if not math.isfinite(f32):
            assert payload_may_be_non_finite(as_f32)
        if not math.isfinite(f64):
            assert payload_may_be_non_finite(as_f64, doubles_only=True)
            assert payload_may_be_non_finite(as_f64)


def test_finite_check_reaches_nested_repeated_and_map_fields():
    traj = sample_messages()["ee/trajectory"]
    assert is_finite(traj)
    traj.waypoints[7].tcp_in_task.orientation.z = math.nan
    assert not is_finite(traj)
    status = sample_messages()["svc/status"]
    status.metrics["bad"] = math.inf
    assert not is_finite(status)
    status = sample_messages()["svc/status"]
    status.inputs[0].latency_p99_ms = -math.inf
    assert not is_finite(status)
