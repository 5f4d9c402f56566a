"""The natnet source: NatNet frame parsing against datagrams the emulator builds, y-up -> z-up, and the service
fed over real UDP on loopback (unicast; multicast where loopback multicast works)."""

from __future__ import annotations

import math
import socket
import struct

import numpy as np
import pytest
from helpers import free_port, wait_for
from hypothesis import given, settings
from hypothesis import strategies as st
from odom_helpers import odom_process, wait_status
from odom_natnet_emulator import Body, NatNetEmulator, frame_packet, garbage_packets, server_info_packet

from umi_core import msgs
from umi_odom.geometry import pose_from_msg, quat_to_matrix, yaw_of
from umi_odom.natnet import (
    NatNetError,
    NatNetSource,
    NatNetSourceConfig,
    parse_frame_of_data,
    split_packet,
)

VERSIONS = [(3, 0), (3, 1), (4, 0), (4, 1), (4, 2)]


def _bodies():
    return [Body(3, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0)),
            Body(7, (-0.5, 0.25, 4.0), (0.0, math.sin(0.3), 0.0, math.cos(0.3)), error_m=0.001, valid=False)]


@pytest.mark.parametrize("version", VERSIONS)
def test_frame_parse_reads_rigid_bodies_after_marker_sets_for_every_bitstream(version):
    data = frame_packet(42, _bodies(), version, marker_sets={"a": [(1, 2, 3)], "bb": [(0, 0, 0)] * 3},
                        unlabeled=[(9, 9, 9)] * 2)
    message_id, payload = split_packet(data)
    assert message_id == 7
    frame = parse_frame_of_data(payload, version)
    assert frame.frame_number == 42
    assert [b.id for b in frame.rigid_bodies] == [3, 7]
    b = frame.rigid_bodies[1]
    assert b.position == pytest.approx((-0.5, 0.25, 4.0))
    assert b.quat_xyzw == pytest.approx((0.0, math.sin(0.3), 0.0, math.cos(0.3)), abs=1e-7)
    assert b.mean_error_m == pytest.approx(0.001) and not b.tracking_valid
    assert frame.rigid_bodies[0].tracking_valid


def test_every_truncation_and_the_emulators_garbage_raise_only_natnet_errors():
    data = frame_packet(1, _bodies(), (4, 1))
    for cut in range(len(data)):
        with pytest.raises(NatNetError):
            message_id, payload = split_packet(data[:cut])
            parse_frame_of_data(payload, (4, 1))
    reasons = set()
    for bad in garbage_packets((4, 1)):
        try:
            message_id, payload = split_packet(bad)
            if message_id == 7:
                parse_frame_of_data(payload, (4, 1))
        except NatNetError as exc:
            reasons.add(exc.reason)
    assert reasons == {"truncated", "bad_count"}


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400), st.sampled_from(VERSIONS))
def test_random_bytes_never_raise_anything_but_natnet_error(payload, version):
    try:
        parse_frame_of_data(payload, version)
    except NatNetError:
        pass


def _measure(source: NatNetSource, datagram: bytes):
    return source.handle_datagram(datagram, receive_ns=10_000_000_000)


def test_y_up_conversion_selection_and_skip_reasons():
    source = NatNetSource(NatNetSourceConfig(rigid_body_id=7, latency_s=0.008), lambda m: None)
    yaw = 0.6  # a turn about Motive's up (+y) is a turn about our z by the same angle
    body = Body(7, (1.0, 0.3, -2.0), (0.0, math.sin(yaw / 2), 0.0, math.cos(yaw / 2)))
    m = _measure(source, frame_packet(1, [Body(1, (0, 0, 0), (0, 0, 0, 1)), body]))
    assert m.position_m == pytest.approx([1.0, 2.0, 0.3], abs=1e-6)  # x = x, y = -z, z = y
    rot = quat_to_matrix(m.orientation_wxyz)
    assert yaw_of(rot) == pytest.approx(yaw, abs=1e-6) and rot[2, 2] == pytest.approx(1.0)
    assert m.stamp_ns == 10_000_000_000 - 8_000_000

    assert _measure(source, frame_packet(1, [body])) is None  # same frame number again
    assert _measure(source, frame_packet(2, [Body(1, (0, 0, 0), (0, 0, 0, 1))])) is None
    assert _measure(source, frame_packet(3, [Body(7, (0, 0, 0), (0, 0, 0, 1), valid=False)])) is None
    assert _measure(source, frame_packet(4, [Body(7, (math.nan, 0, 0), (0, 0, 0, 1))])) is None
    assert _measure(source, frame_packet(5, [Body(7, (0, 0, 0), (0, 0, 0, 0.5))])) is None
    assert _measure(source, b"\x07\x00") is None
    counts = source.metrics()
    for reason in ("stale_frame", "rigid_body_missing", "tracking_lost", "non_finite", "bad_quaternion",
                   "truncated"):
        assert counts[f"natnet_{reason}"] == 1, reason
    assert counts["natnet_accepted"] == 1


def test_server_info_sets_the_bitstream_version():
    source = NatNetSource(NatNetSourceConfig(natnet_version="4.1", rigid_body_id=1), lambda m: None)
    assert _measure(source, server_info_packet((3, 1))) is None
    assert source.version == (3, 1)
    # A 3.1 frame (no section sizes) now parses; with the 4.1 layout it would be misread.
    assert _measure(source, frame_packet(9, [Body(1, (0, 0, 0), (0, 0, 0, 1))], (3, 1))) is not None
    assert (source.metrics()["natnet_version_major"], source.metrics()["natnet_version_minor"]) == (3, 1)


def test_config_refuses_a_bitstream_it_cannot_parse():
    with pytest.raises(ValueError, match="older than 3.0"):
        NatNetSourceConfig(natnet_version="2.10")


def _check_poses_track_the_emulator(bus, emulator: NatNetEmulator, n: int = 30) -> list[msgs.BasePose]:
    poses: list[msgs.BasePose] = []
    bus.subscriber("odom/pose", poses.append)
    wait_for(lambda: len(poses) >= n, 20.0, what=f"{n} mocap poses")
    for pose in poses[-10:]:
        assert pose.source == msgs.BasePose.SOURCE_MOCAP
        p, q = pose_from_msg(pose.base_in_task)
        assert abs(math.hypot(p[0], p[1]) - 0.5) < 1e-4 and p[2] == pytest.approx(0.3, abs=1e-5)  # the circle
        assert 0.0 <= pose.estimated_latency_s < 1.0
    return poses


def test_service_over_unicast_udp_counts_garbage_and_keeps_streaming(tmp_path):
    emulator = NatNetEmulator((4, 1), rate_hz=100.0, body_id=5, garbage_every=10).start()
    try:
        params = {"source": "natnet", "natnet": {
            "mode": "unicast", "server_address": "127.0.0.1", "command_port": emulator.command_port,
            "local_address": "127.0.0.1", "rigid_body_id": 5, "keepalive_s": 0.2}}
        with odom_process(tmp_path, "n1", params) as (proc, bus, statuses):
            _check_poses_track_the_emulator(bus, emulator)
            status = wait_status(statuses, lambda m: m["natnet_truncated"] >= 1 and m["natnet_bad_count"] >= 1,
                                 20.0, "garbage counted in the status")
            assert status.metrics["natnet_accepted"] > 20 and status.metrics["natnet_other_message"] >= 0
            assert emulator.connects >= 1 and emulator.keepalives >= 1  # it connected, then kept the stream alive
            assert proc.poll() is None
    finally:
        emulator.stop()


def _loopback_multicast_works(group: str) -> bool:
    port = free_port()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        try:
            rx.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            rx.bind(("", port))
            rx.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                          socket.inet_aton(group) + socket.inet_aton("127.0.0.1"))
            rx.settimeout(0.5)
            tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
            tx.sendto(struct.pack("<H", 1), (group, port))
            return rx.recv(16) == struct.pack("<H", 1)
        except OSError:
            return False


def test_service_over_multicast_on_loopback(tmp_path):
    group = "239.255.42.99"
    if not _loopback_multicast_works(group):
        pytest.skip("multicast on the loopback interface does not work on this machine")
    data_port = free_port()
    emulator = NatNetEmulator((4, 0), rate_hz=100.0, body_id=1, multicast=(group, data_port)).start()
    try:
        params = {"source": "natnet", "natnet": {
            "mode": "multicast", "multicast_group": group, "data_port": data_port, "local_address": "127.0.0.1",
            "server_address": "127.0.0.1", "command_port": emulator.command_port, "natnet_version": "4.0"}}
        with odom_process(tmp_path, "n2", params) as (proc, bus, statuses):
            poses = _check_poses_track_the_emulator(bus, emulator)
            # The heading follows the circle's tangent, turned into our frame (Motive yaw = angle + 90 deg).
            p, q = pose_from_msg(poses[-1].base_in_task)
            heading = yaw_of(quat_to_matrix(q))
            assert abs(math.remainder(heading - (math.atan2(p[1], p[0]) + math.pi / 2), math.tau)) < 1e-3
            assert np.isfinite(p).all()
    finally:
        emulator.stop()
