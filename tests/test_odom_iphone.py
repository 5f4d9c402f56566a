"""The iphone source without the network: the app's payload (column-major!), ARKit y-up -> task z-up, the phone
mount, every malformed class with its reason, and the uptime-to-wall-clock mapping."""

from __future__ import annotations

import base64
import struct

import numpy as np
import pytest
from odom_helpers import GOOD_AR_PHONE as GOOD
from odom_helpers import MALFORMED, arkit_payload

from umi_odom.geometry import invert, quat_to_matrix, rpy_to_matrix, transform, yaw_of
from umi_odom.iphone import (
    ARKIT_TO_TASK,
    ArkitToBase,
    IphoneSource,
    IphoneSourceConfig,
    PayloadRejected,
    UptimeClock,
    decode_arkit_payload,
)


def _pose(rpy, position) -> np.ndarray:
    return transform(rpy_to_matrix(*rpy), np.asarray(position, dtype=float))


def test_payload_is_column_major_and_the_timestamp_a_float64():
    t = _pose((0.3, -0.2, 1.1), (1.5, -2.0, 0.25))
    decoded, stamp_s = decode_arkit_payload(arkit_payload(t, 86_400.123456))
    assert decoded == pytest.approx(t, abs=1e-6)
    assert stamp_s == 86_400.123456
    # The translation sits in floats 12..14 (column 3): read row-major it would land in the last row.
    raw = base64.b64decode(arkit_payload(t, 1.0))
    assert struct.unpack_from("<3f", raw, 48) == pytest.approx((1.5, -2.0, 0.25))


def test_arkit_world_to_task_frame_is_a_rotation_taking_up_to_up():
    assert np.linalg.det(ARKIT_TO_TASK) == pytest.approx(1.0)
    assert ARKIT_TO_TASK @ (0, 1, 0) == pytest.approx((0, 0, 1))  # ARKit +y (against gravity) -> our +z
    assert ARKIT_TO_TASK @ (0, 0, 1) == pytest.approx((1, 0, 0))  # ARKit +z (toward the viewer) -> our +x
    # A phone held level 2 m up ARKit's y and 1 m along its z is 1 m ahead and 2 m up in the task frame.
    to_base = ArkitToBase((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert to_base(_pose((0, 0, 0), (0.0, 2.0, 1.0)))[:3, 3] == pytest.approx((1.0, 0.0, 2.0))


def test_base_pose_is_phone_pose_composed_with_the_mount():
    cfg = IphoneSourceConfig()
    to_base = ArkitToBase(cfg.phone_in_base_position_m, cfg.phone_in_base_rpy_deg)
    base_phone = _pose(np.deg2rad(cfg.phone_in_base_rpy_deg), cfg.phone_in_base_position_m)
    task_base = _pose((0.05, -0.1, 2.0), (1.0, 2.0, 0.3))
    task_ar = transform(ARKIT_TO_TASK, np.zeros(3))
    ar_phone = invert(task_ar) @ task_base @ base_phone
    got = to_base(ar_phone)
    assert got == pytest.approx(task_base, abs=1e-9)


def test_default_mount_makes_the_robot_start_near_yaw_zero():
    """Build the ARKit world as ARKit does at session start (y up, -z = the camera's horizontal viewing direction,
    origin at the phone) for a robot standing level; the robot must come out at yaw 0, the phone at the origin."""
    cfg = IphoneSourceConfig()
    base_phone = _pose(np.deg2rad(cfg.phone_in_base_rpy_deg), cfg.phone_in_base_position_m)
    cam = base_phone[:3, :3]
    look = -cam[:, 2]
    assert look[0] < -0.8 and look[2] > 0.4  # the default camera looks backwards and 30 degrees up
    y_a = np.array([0.0, 0.0, 1.0])
    z_a = -np.array([look[0], look[1], 0.0]) / np.hypot(look[0], look[1])
    world_ar = transform(np.column_stack([np.cross(y_a, z_a), y_a, z_a]), base_phone[:3, 3])
    ar_phone = invert(world_ar) @ base_phone
    task_base = ArkitToBase(cfg.phone_in_base_position_m, cfg.phone_in_base_rpy_deg)(ar_phone)
    assert yaw_of(task_base[:3, :3]) == pytest.approx(0.0, abs=1e-9)
    assert task_base[:3, :3] == pytest.approx(np.eye(3), abs=1e-9)
    assert task_base[:3, 3] == pytest.approx(-np.asarray(cfg.phone_in_base_position_m), abs=1e-9)


@pytest.mark.parametrize("reason", sorted(MALFORMED))
def test_every_malformed_class_is_rejected_with_its_reason(reason):
    with pytest.raises(PayloadRejected) as info:
        decode_arkit_payload(MALFORMED[reason])
    assert info.value.reason == reason
    assert str(info.value)  # a sentence for the log


def test_source_counts_rejections_and_keeps_accepting():
    source = IphoneSource(IphoneSourceConfig(), emit=lambda m: None)
    source.on_connect("phone-1")
    assert source.handle_payload(arkit_payload(GOOD, 100.0), 1_000_000_000_000) is not None
    for payload in MALFORMED.values():
        assert source.handle_payload(payload, 1_000_010_000_000) is None
    assert source.handle_payload(arkit_payload(GOOD, 100.0), 1_000_020_000_000) is None  # same ARKit time again
    assert source.handle_payload(arkit_payload(GOOD, 100.02), 1_000_030_000_000) is not None
    metrics = source.metrics()
    for reason in [*MALFORMED, "timestamp_not_increasing"]:
        assert metrics[f"iphone_rejected_{reason}"] == 1, reason
    assert metrics["iphone_accepted"] == 2 and metrics["iphone_rejected"] == len(MALFORMED) + 1
    # A reconnect may bring a new ARKit world: the pose stream says so by its reset count.
    source.on_connect("phone-2")
    m = source.handle_payload(arkit_payload(GOOD, 5.0), 1_000_040_000_000)  # rebooted phone: uptime restarted
    assert m is not None and m.reset_count == 1


def test_uptime_clock_takes_the_fastest_delivery_in_its_window_as_the_fixed_latency():
    clock = UptimeClock(window_s=2.0, fixed_latency_s=0.14)
    offset_ns = 1_700_000_000_000_000_000
    delays_s = [0.030, 0.010, 0.050, 0.012, 0.020]  # transport jitter beyond the fastest delivery
    for k, delay_s in enumerate(delays_s):
        device_s = 1000.0 + k / 60
        receive_ns = offset_ns + int(round(device_s * 1e9)) + int(delay_s * 1e9)
        stamp_ns = clock.stamp_ns(device_s, receive_ns)
        # stamp = device time + the smallest offset seen so far - 0.14 s; never later than receive - 0.14 s.
        assert stamp_ns <= receive_ns - 140_000_000
    fastest = offset_ns + 10_000_000
    assert clock.offset_ns() == pytest.approx(fastest, abs=2)
    # Later samples beyond the window replace the old minimum (clocks drift; a phone reboots).
    device_s = 1010.0
    receive_ns = offset_ns + int(round(device_s * 1e9)) + 25_000_000
    clock.stamp_ns(device_s, receive_ns)
    assert clock.offset_ns() == pytest.approx(offset_ns + 25_000_000, abs=2)


def test_measurement_stamp_and_orientation_from_a_payload():
    source = IphoneSource(IphoneSourceConfig(fixed_latency_s=0.1), emit=lambda m: None)
    to_base = ArkitToBase(source.cfg.phone_in_base_position_m, source.cfg.phone_in_base_rpy_deg)
    receive_ns = 1_700_000_000_000_000_000
    m = source.handle_payload(arkit_payload(GOOD, 500.0), receive_ns)
    assert m.stamp_ns == receive_ns - 100_000_000  # the first message is the fastest so far
    assert quat_to_matrix(m.orientation_wxyz) == pytest.approx(to_base(GOOD)[:3, :3], abs=1e-6)


def test_fake_phone_payload_is_the_apps_format():
    from umi_odom.fake_phone import circling_phone, encode_arkit_payload

    t = circling_phone(2.0)
    assert encode_arkit_payload(t, 12.5) == arkit_payload(t.astype(np.float32), 12.5)
    decoded, stamp_s = decode_arkit_payload(encode_arkit_payload(t, 12.5))
    assert decoded == pytest.approx(t, abs=1e-6) and stamp_s == 12.5
