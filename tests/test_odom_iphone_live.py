"""The iphone source as its own process, driven by real Socket.IO clients speaking the iPhoneVIO app's format:
long-polling upgraded to WebSocket, polling only, and a raw WebSocket with permessage-deflate as the app's
Starscream client opens it. Malformed payloads in between are counted and the connection stays up."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
from helpers import free_port, wait_for
from odom_helpers import MALFORMED, arkit_payload, odom_process, wait_status

from umi_core import msgs
from umi_odom.geometry import pose_from_msg, rpy_to_matrix, transform
from umi_odom.iphone import ArkitToBase, IphoneSourceConfig

socketio = pytest.importorskip("socketio")
pytest.importorskip("requests", reason="socketio.Client needs requests (python-socketio[client])")
pytest.importorskip("websocket", reason="socketio.Client needs websocket-client (python-socketio[client])")


def _phone_pose(k: int) -> np.ndarray:
    """Pose k of the stream: the phone tilted, 1.2 m up, moving 1 cm per update along ARKit's z (our x)."""
    return transform(rpy_to_matrix(0.2, 0.4, 0.1), np.array([0.0, 1.2, 0.01 * k]))


def _expected_base(k: int) -> np.ndarray:
    cfg = IphoneSourceConfig()
    return ArkitToBase(cfg.phone_in_base_position_m, cfg.phone_in_base_rpy_deg)(_phone_pose(k))[:3, 3]


def _stream(client, start_k: int, n: int, uptime_offset_s: float = 0.0, malformed_every: int = 0) -> int:
    """Send n good updates at ~100 Hz (plus the malformed set in between); returns the number of bad ones sent.
    The phone's uptime clock is our monotonic clock (+ an offset: another boot)."""
    bad = list(MALFORMED.values())
    sent_bad = 0
    for i in range(n):
        k = start_k + i
        client.emit("update", arkit_payload(_phone_pose(k), time.monotonic() + uptime_offset_s))
        if malformed_every and i % malformed_every == 0 and sent_bad < len(bad):
            client.emit("update", bad[sent_bad])
            sent_bad += 1
        time.sleep(0.01)
    return sent_bad


def test_socketio_client_polling_then_websocket_with_malformed_payloads(tmp_path):
    port = free_port()
    with odom_process(tmp_path, "i1", {"source": "iphone", "iphone": {"host": "127.0.0.1", "port": port}}) as (
            proc, bus, statuses):
        poses: list[msgs.BasePose] = []
        bus.subscriber("odom/pose", poses.append)
        client = socketio.Client(reconnection=False)
        client.connect(f"http://127.0.0.1:{port}")  # default transports: long-polling, then the upgrade
        try:
            sent_bad = _stream(client, 0, 120, malformed_every=10)
            assert sent_bad == len(MALFORMED)
            client.emit("buttons", {"record": True})  # an event the bridge does not use: counted, ignored
            assert client.connected and client.transport() == "websocket"
            wait_for(lambda: len(poses) >= 110, 15.0, what="poses from the good updates")
            status = wait_status(statuses, lambda m: m.get("iphone_accepted", 0) >= 120, 15.0, "accepted count")
            for reason in MALFORMED:
                assert status.metrics[f"iphone_rejected_{reason}"] == 1, reason
            assert status.metrics["iphone_clients"] == 1 and status.metrics["iphone_disconnects"] == 0
            assert status.metrics["iphone_other_events"] == 1 and status.metrics["iphone_handler_errors"] == 0
            # Good updates keep flowing after the garbage, on the same connection.
            before = len(poses)
            _stream(client, 120, 30)
            wait_for(lambda: len(poses) >= before + 25, 10.0, what="poses after the malformed ones")
            assert client.connected
        finally:
            client.disconnect()
        last = poses[-1]
        assert last.source == msgs.BasePose.SOURCE_IPHONE_VIO and last.reset_count == 0
        p, _ = pose_from_msg(last.base_in_task)
        assert p == pytest.approx(_expected_base(149), abs=1e-4)
        assert last.estimated_latency_s == pytest.approx(0.14, abs=0.1)  # fixed latency + the jitter above the min
        # The twist (finite differences, base frame) points along the task-frame motion (+x), ~1 cm per ~10 ms.
        base_rot = IphoneSourceConfig()
        task_base = ArkitToBase(base_rot.phone_in_base_position_m, base_rot.phone_in_base_rpy_deg)(_phone_pose(149))
        v_task = task_base[:3, :3] @ [last.base_twist.linear_mps.x, last.base_twist.linear_mps.y,
                                      last.base_twist.linear_mps.z]
        assert 0.2 < v_task[0] < 3.0 and abs(v_task[1]) < 0.1 * v_task[0] and abs(v_task[2]) < 0.1 * v_task[0]
        assert proc.poll() is None


def test_polling_only_client_and_reconnect_count_a_reset(tmp_path):
    port = free_port()
    with odom_process(tmp_path, "i2", {"source": "iphone", "iphone": {"host": "127.0.0.1", "port": port}}) as (
            proc, bus, statuses):
        poses: list[msgs.BasePose] = []
        bus.subscriber("odom/pose", poses.append)
        for session in range(2):  # the app restarting: a new connection, maybe a new ARKit world
            client = socketio.Client(reconnection=False)
            client.connect(f"http://127.0.0.1:{port}", transports=["polling"])
            try:
                assert client.transport() == "polling"
                _stream(client, 0, 30, uptime_offset_s=-1000.0 * session)
                wait_for(lambda n=30 * (session + 1) - 3: len(poses) >= n, 15.0, what="poses over long-polling")
            finally:
                client.disconnect()
        assert poses[-1].reset_count == 1 and poses[0].reset_count == 0


def test_raw_websocket_with_permessage_deflate_like_the_app(tmp_path):
    ws_client = pytest.importorskip("websockets.sync.client")
    port = free_port()
    with odom_process(tmp_path, "i3", {"source": "iphone", "iphone": {"host": "127.0.0.1", "port": port}}) as (
            _proc, bus, _statuses):
        poses: list[msgs.BasePose] = []
        bus.subscriber("odom/pose", poses.append)
        url = f"ws://127.0.0.1:{port}/socket.io/?EIO=4&transport=websocket"
        with ws_client.connect(url, compression="deflate", origin=f"ws://127.0.0.1:{port}", close_timeout=1) as ws:
            assert "permessage-deflate" in ws.response.headers.get("Sec-WebSocket-Extensions", "")
            assert ws.recv(timeout=5).startswith("0")  # Engine.IO open
            ws.send("40")  # Socket.IO connect to the default namespace
            assert ws.recv(timeout=5).startswith("40")
            for k in range(20):
                ws.send("42" + json.dumps(["update", arkit_payload(_phone_pose(k), time.monotonic())]))
                time.sleep(0.01)
            wait_for(lambda: len(poses) >= 20, 10.0, what="poses over a compressed WebSocket")
        p, _ = pose_from_msg(poses[-1].base_in_task)
        assert p == pytest.approx(_expected_base(19), abs=1e-4) and math.isfinite(poses[-1].estimated_latency_s)
