"""Source ``iphone``: the public iPhoneVIO app (ARKit world tracking) over Socket.IO.

The phone is the Socket.IO client; this is the server (default port 5555, default namespace, event "update").
Each "update" carries a base64 string of 72 bytes: 16 float32 = the 4x4 ARKit camera transform in column-major
order (column 0 first), then one float64 = the ARKit timestamp (s, device uptime clock).

Frames:
- ARKit world: gravity-aligned, +y up, x and z horizontal (fixed at session start; -z = where the camera looked).
- ARKit camera ("phone" frame here): +x right, +y up (sensor landscape orientation), looks along -z.
- task frame (ours): x forward, y left, z up.

Axis mapping, task <- ARKit world: x_task = z_ar, y_task = x_ar, z_task = y_ar (a proper rotation, det +1). ARKit's
up becomes our up; of the two horizontal choices that keep a right-handed frame we take the one whose +x is ARKit's
+z, i.e. opposite to the camera's initial viewing direction. The phone sits on the robot's rear with its camera
looking backwards, so ARKit +z is the robot's forward at session start: the robot starts near yaw 0.

Base pose: T_task_base = C * T_ar_phone * T_phone_base, with T_phone_base = inverse of the configured phone pose in
the base frame.

Time: ARKit stamps are device uptime. offset = min over a sliding window of (receive wall time - ARKit time) is the
clock offset plus the fastest delivery seen; stamp = ARKit time + offset - fixed_latency_s, so the fastest message
is taken to be fixed_latency_s old (0.14 s, measured by the paper) and slower ones older by their extra delay.
"""

from __future__ import annotations

import base64
import binascii
import logging
import math
import socket
import struct
import threading
import time
from collections import deque

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from umi_core import msgs
from umi_core.logutil import RateLimitedLog
from umi_odom.geometry import invert, matrix_to_quat, rpy_to_matrix, transform
from umi_odom.measurement import Emit, PoseMeasurement

log = logging.getLogger(__name__)

ARKIT_PAYLOAD_BYTES = 72
_PAYLOAD = struct.Struct("<16fd")  # the phone is little-endian (ARM); float32 matrix, float64 timestamp

# Task frame <- ARKit world (see the module doc for why this mapping).
ARKIT_TO_TASK = np.array([
    [0.0, 0.0, 1.0],
    [1.0, 0.0, 0.0],
    [0.0, 1.0, 0.0],
])

# Reasons a payload is rejected (metrics iphone_rejected_<reason>).
NOT_A_STRING = "not_a_string"
BAD_BASE64 = "bad_base64"
WRONG_LENGTH = "wrong_length"
NON_FINITE = "non_finite"
BAD_LAST_ROW = "bad_last_row"
NOT_ORTHONORMAL = "not_orthonormal"
NOT_RIGHT_HANDED = "not_right_handed"
BAD_TIMESTAMP = "bad_timestamp"
TIMESTAMP_NOT_INCREASING = "timestamp_not_increasing"
REJECT_REASONS = (NOT_A_STRING, BAD_BASE64, WRONG_LENGTH, NON_FINITE, BAD_LAST_ROW, NOT_ORTHONORMAL,
                  NOT_RIGHT_HANDED, BAD_TIMESTAMP, TIMESTAMP_NOT_INCREASING)


class PayloadRejected(ValueError):
    def __init__(self, reason: str, detail: str):
        super().__init__(detail)
        self.reason = reason


class IphoneSourceConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    host: str = Field("0.0.0.0", description="address the Socket.IO server listens on")
    port: int = Field(5555, ge=1, le=65535, description="the iPhoneVIO app's default port")
    # Phone (ARKit camera frame) in the base frame. Default: the official 60-degree rear mount as the official
    # deployment configured it (real-wbc/scripts/run_pose_estimator.py), mm-rounded: the phone 0.106 m behind,
    # 0.037 m right of and 0.159 m above the base origin, held landscape with its long side along base y, its
    # screen plane at 60 degrees to the robot's back, the camera looking backwards and 30 degrees up.
    # rpy (120, 0, 90) deg gives exactly that: phone x = base y, phone y = (0.5, 0, 0.866), phone z = (0.866, 0, -0.5).
    phone_in_base_position_m: tuple[float, float, float] = (-0.106, -0.037, 0.159)
    phone_in_base_rpy_deg: tuple[float, float, float] = (120.0, 0.0, 90.0)
    fixed_latency_s: float = Field(0.14, ge=0.0, le=2.0, description="age of the fastest message (paper: 0.14 s)")
    clock_window_s: float = Field(10.0, gt=0.0, description="window of the running minimum of the clock offset")
    rigidity_tolerance: float = Field(1e-3, gt=0.0, lt=0.5, description="max |R^T R - I|, |det R - 1|, last row")


def decode_arkit_payload(payload: object, tolerance: float = 1e-3) -> tuple[np.ndarray, float]:
    """(4x4 T_ar_phone, ARKit timestamp s) of one "update" payload; PayloadRejected(reason) if malformed."""
    if not isinstance(payload, str):
        raise PayloadRejected(NOT_A_STRING, f"the payload is a {type(payload).__name__}, not a base64 string")
    try:
        raw = base64.b64decode(payload, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise PayloadRejected(BAD_BASE64, f"the payload is not valid base64 ({exc})") from None
    if len(raw) != ARKIT_PAYLOAD_BYTES:
        raise PayloadRejected(WRONG_LENGTH, f"the payload decodes to {len(raw)} bytes, not {ARKIT_PAYLOAD_BYTES}")
    values = _PAYLOAD.unpack(raw)
    # Column-major: the first four floats are column 0. Filling rows and transposing puts them in columns.
    t = np.array(values[:16], dtype=np.float64).reshape(4, 4).T
    stamp_s = values[16]
    if not (np.isfinite(t).all() and math.isfinite(stamp_s)):
        raise PayloadRejected(NON_FINITE, "the transform or timestamp holds a NaN or infinity")
    if np.abs(t[3] - (0.0, 0.0, 0.0, 1.0)).max() > tolerance:
        raise PayloadRejected(BAD_LAST_ROW, f"the last row is {t[3].round(4).tolist()}, not [0, 0, 0, 1]")
    rot = t[:3, :3]
    if np.abs(rot.T @ rot - np.eye(3)).max() > tolerance:
        raise PayloadRejected(NOT_ORTHONORMAL, "the rotation part is not orthonormal (R^T R != I)")
    det = float(np.linalg.det(rot))
    if abs(det - 1.0) > tolerance:
        raise PayloadRejected(NOT_RIGHT_HANDED, f"the rotation part has determinant {det:.4f}, not +1")
    if stamp_s <= 0.0:
        raise PayloadRejected(BAD_TIMESTAMP, f"the ARKit timestamp {stamp_s} s is not positive")
    return t, stamp_s


class ArkitToBase:
    """T_task_base from T_ar_phone: axis change on the world side, the mount on the phone side."""

    def __init__(self, phone_in_base_position_m, phone_in_base_rpy_deg):
        base_phone = transform(rpy_to_matrix(*np.deg2rad(phone_in_base_rpy_deg)), np.asarray(phone_in_base_position_m))
        self.phone_base = invert(base_phone)
        self.task_ar = transform(ARKIT_TO_TASK, np.zeros(3))

    def __call__(self, ar_phone: np.ndarray) -> np.ndarray:
        return self.task_ar @ ar_phone @ self.phone_base


class UptimeClock:
    """Maps the phone's uptime clock to our wall clock with a sliding-window minimum of the offset (O(1) amortised)."""

    def __init__(self, window_s: float, fixed_latency_s: float):
        self.window_ns = int(window_s * 1e9)
        self.fixed_latency_ns = int(round(fixed_latency_s * 1e9))
        self._window: deque[tuple[int, int]] = deque()  # (receive_ns, offset_ns), offsets increasing

    def reset(self) -> None:
        self._window.clear()

    def offset_ns(self) -> int | None:
        return self._window[0][1] if self._window else None

    def stamp_ns(self, device_time_s: float, receive_ns: int) -> int:
        device_ns = int(round(device_time_s * 1e9))
        offset = receive_ns - device_ns
        window = self._window
        while window and window[-1][1] >= offset:  # a smaller offset makes the larger ones before it irrelevant
            window.pop()
        window.append((receive_ns, offset))
        while window[0][0] < receive_ns - self.window_ns:
            window.popleft()
        return device_ns + window[0][1] - self.fixed_latency_ns


class IphoneSource:
    source_enum = msgs.BasePose.SOURCE_IPHONE_VIO

    def __init__(self, cfg: IphoneSourceConfig, emit: Emit):
        self.cfg = cfg
        self._emit = emit
        self.to_base = ArkitToBase(cfg.phone_in_base_position_m, cfg.phone_in_base_rpy_deg)
        self.clock = UptimeClock(cfg.clock_window_s, cfg.fixed_latency_s)
        self.rejected = dict.fromkeys(REJECT_REASONS, 0)
        self.accepted = 0
        self.connects = 0
        self.disconnects = 0
        self.clients: set[str] = set()
        self.other_events = 0
        self.handler_errors = 0
        self.reset_count = 0
        self._last_stamp_s: float | None = None
        self._lock = threading.Lock()  # two phones, or a reconnect racing the old socket, must not interleave
        self._rl = RateLimitedLog(log, interval_s=1.0)
        self._server = None
        self._thread: threading.Thread | None = None

    # --- the pure part: one payload -> one measurement (tests call it directly) ---------------------------------
    def handle_payload(self, payload: object, receive_ns: int) -> PoseMeasurement | None:
        with self._lock:
            try:
                ar_phone, stamp_s = decode_arkit_payload(payload, self.cfg.rigidity_tolerance)
                if self._last_stamp_s is not None and stamp_s <= self._last_stamp_s:
                    raise PayloadRejected(TIMESTAMP_NOT_INCREASING,
                                          f"ARKit timestamp {stamp_s:.6f} s is not after the last one")
            except PayloadRejected as exc:
                self.rejected[exc.reason] += 1
                self._rl.warning(exc.reason, "rejected an iPhone update: %s", exc)
                return None
            self._last_stamp_s = stamp_s
            self.accepted += 1
            task_base = self.to_base(ar_phone)
            return PoseMeasurement(
                stamp_ns=self.clock.stamp_ns(stamp_s, receive_ns),
                position_m=task_base[:3, 3].copy(),
                orientation_wxyz=matrix_to_quat(task_base[:3, :3]),
                reset_count=self.reset_count,
            )

    def on_connect(self, sid: str) -> None:
        with self._lock:
            self.connects += 1
            self.clients.add(sid)
            # A new connection may be a restarted app with a new ARKit world (and a rebooted phone restarts its
            # uptime clock): re-anchor the clock and tell consumers the task frame may have jumped.
            if self.accepted:
                self.reset_count += 1
            self.clock.reset()
            self._last_stamp_s = None
        log.info("iPhone connected (%s); %d client(s)", sid, len(self.clients))

    def on_disconnect(self, sid: str) -> None:
        with self._lock:
            self.disconnects += 1
            self.clients.discard(sid)
        log.info("iPhone disconnected (%s)", sid)

    # --- the Socket.IO server -----------------------------------------------------------------------------------
    def start(self) -> None:
        import socketio
        from werkzeug.serving import WSGIRequestHandler, make_server

        # Threading mode: python-engineio serves WebSocket through simple-websocket on Werkzeug's threaded server,
        # so no eventlet/gevent monkey-patching leaks into the rest of the process. async_handlers=False runs each
        # "update" in the connection's own thread: in order, and no thread per message. Origin checks protect
        # browsers; the phone is a native app whose WebSocket library sends an Origin of its own: accept any.
        sio = socketio.Server(async_mode="threading", async_handlers=False, cors_allowed_origins="*",
                              logger=False, engineio_logger=False)

        @sio.event
        def connect(sid, environ, auth=None):
            self.on_connect(sid)

        @sio.event
        def disconnect(sid, reason=None):
            self.on_disconnect(sid)

        @sio.on("update")
        def update(sid, data=None, *rest):
            receive_ns = time.time_ns()
            try:
                m = self.handle_payload(data, receive_ns)
                if m is not None:
                    self._emit(m)
            except Exception as exc:  # never let an error reach python-socketio, which would drop the phone
                self.handler_errors += 1
                self._rl.warning("handler", "handling an iPhone update failed (%r); the connection stays up", exc)

        @sio.on("*")
        def other(event, sid, *args):
            self.other_events += 1
            # One log topic for all: the event name comes from the peer and must not grow the limiter's table.
            self._rl.warning("other_event", "ignored Socket.IO event %r from the iPhone (only 'update' is used)",
                             str(event)[:64])

        class QuietHandler(WSGIRequestHandler):
            # Werkzeug logs every polling request at INFO (60/s) and the bytes a closed WebSocket leaves behind.
            def log(self, type, message, *args):
                log.debug("http: " + message, *args)

        # We bind the socket ourselves: Werkzeug answers a taken port with sys.exit(1) and two lines on stderr.
        listener = socket.socket(socket.AF_INET6 if ":" in self.cfg.host else socket.AF_INET, socket.SOCK_STREAM)
        try:
            listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as http.server does
            listener.bind((self.cfg.host, self.cfg.port))
            listener.listen(128)
        except OSError as exc:
            listener.close()
            from umi_core.compose import ComposeError

            raise ComposeError(
                f"iphone: cannot listen on {self.cfg.host}:{self.cfg.port} ({exc.strerror}); is another odom "
                "running? Set iphone.port (and the app's port) to a free one") from None
        try:
            self._server = make_server(self.cfg.host, self.cfg.port, socketio.WSGIApp(sio), threaded=True,
                                       request_handler=QuietHandler, fd=listener.fileno())
        finally:
            listener.close()  # Werkzeug works on its own duplicate of the descriptor
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.2},
                                        name="odom-iphone-http", daemon=True)
        self._thread.start()
        log.info("iPhoneVIO Socket.IO server on %s:%d", self.cfg.host, self.port)

    @property
    def port(self) -> int:
        return self._server.port if self._server is not None else self.cfg.port

    def stop(self) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def metrics(self) -> dict[str, float]:
        out = {f"iphone_rejected_{r}": n for r, n in self.rejected.items()}
        offset = self.clock.offset_ns()
        out.update(
            iphone_accepted=self.accepted, iphone_rejected=sum(self.rejected.values()),
            iphone_clients=len(self.clients), iphone_connects=self.connects, iphone_disconnects=self.disconnects,
            iphone_other_events=self.other_events, iphone_handler_errors=self.handler_errors,
        )
        if offset is not None:
            out["iphone_clock_offset_s"] = offset * 1e-9
        return out
