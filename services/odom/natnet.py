"""Source ``natnet``: OptiTrack Motive's NatNet data stream (UDP), one rigid body = the Go2 body.

NatNet packets are ``uint16 message id, uint16 payload bytes, payload`` (little-endian). We use:
- NAT_CONNECT (0), sent to Motive's command port: asks for NAT_SERVERINFO (1), which tells the bitstream version;
- NAT_KEEPALIVE (10), sent every keepalive_s in unicast so Motive keeps streaming to us;
- NAT_FRAMEOFDATA (7), parsed up to the rigid bodies (NatNet 3.x/4.x): frame number; marker sets; legacy
  unlabeled markers; rigid bodies (id int32, position 3 float32, quaternion qx qy qz qw float32, mean marker error
  float32, params int16 whose bit 0 = tracking valid). From bitstream 4.1 on, every section count is followed by
  the section's size in bytes. The rest of the frame (skeletons, assets, labeled markers, force plates, devices,
  timing) is not needed and not parsed.

Multicast (Motive's default): the data arrive on multicast_group:data_port. Unicast: as in the NatNet SDK's Python
client, Motive streams to the address the connect request came from, so one socket sends and receives.

Motive's default up axis is +y. Task frame <- Motive: x_task = x, y_task = -z, z_task = y (a rotation of +90 deg
about x); the same change is applied to the rigid body's own axes, so a rigid body created with the robot level
reads as level here. T_task_base = T_task_rigidbody * T_rigidbody_base (configured, default identity).

A short or inconsistent packet is counted by reason and skipped; the socket and the service go on.
"""

from __future__ import annotations

import logging
import math
import selectors
import socket
import struct
import threading
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from umi_core import msgs
from umi_core.logutil import RateLimitedLog
from umi_odom.geometry import matrix_to_quat, quat_to_matrix, rpy_to_matrix, transform
from umi_odom.measurement import Emit, PoseMeasurement

log = logging.getLogger(__name__)

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_FRAMEOFDATA = 7
NAT_KEEPALIVE = 10

_HEADER = struct.Struct("<HH")
_INT32 = struct.Struct("<i")
_RIGID_BODY = struct.Struct("<i3f4ffh")  # NatNet >= 3.0: id, pos, quat (x, y, z, w), mean error, params
RIGID_BODY_BYTES = _RIGID_BODY.size  # 38
_MAX_COUNT = 100_000  # no UDP datagram holds more of anything

# Task frame <- Motive's y-up world (and rigid-body axes).
Y_UP_TO_TASK = np.array([
    [1.0, 0.0, 0.0],
    [0.0, 0.0, -1.0],
    [0.0, 1.0, 0.0],
])

# Reasons a packet or frame is not used (metrics natnet_<reason>).
TRUNCATED = "truncated"
BAD_SIZE = "bad_size"
BAD_COUNT = "bad_count"
NON_FINITE = "non_finite"
BAD_QUATERNION = "bad_quaternion"
RIGID_BODY_MISSING = "rigid_body_missing"
TRACKING_LOST = "tracking_lost"
STALE_FRAME = "stale_frame"
OTHER_MESSAGE = "other_message"
UNSUPPORTED_VERSION = "unsupported_version"
SKIP_REASONS = (TRUNCATED, BAD_SIZE, BAD_COUNT, NON_FINITE, BAD_QUATERNION, RIGID_BODY_MISSING, TRACKING_LOST,
                STALE_FRAME, OTHER_MESSAGE, UNSUPPORTED_VERSION)


class NatNetError(ValueError):
    def __init__(self, reason: str, detail: str):
        super().__init__(detail)
        self.reason = reason


@dataclass
class RigidBody:
    id: int
    position: tuple[float, float, float]  # Motive's world frame, m
    quat_xyzw: tuple[float, float, float, float]  # NatNet's order: x, y, z, w
    mean_error_m: float
    tracking_valid: bool


@dataclass
class FrameOfData:
    frame_number: int
    rigid_bodies: list[RigidBody]


def parse_version(text: str) -> tuple[int, int]:
    major, _, minor = text.partition(".")
    return int(major), int(minor or 0)


class _Reader:
    __slots__ = ("buf", "pos")

    def __init__(self, buf: memoryview):
        self.buf = buf
        self.pos = 0

    def need(self, n: int, what: str) -> None:
        if n < 0 or self.pos + n > len(self.buf):
            raise NatNetError(TRUNCATED, f"the frame ends inside {what} (byte {self.pos} of {len(self.buf)})")

    def int32(self, what: str) -> int:
        self.need(4, what)
        (v,) = _INT32.unpack_from(self.buf, self.pos)
        self.pos += 4
        return v

    def count(self, what: str, min_item_bytes: int) -> int:
        n = self.int32(f"the {what} count")
        if not 0 <= n <= _MAX_COUNT or n * min_item_bytes > len(self.buf) - self.pos:
            raise NatNetError(BAD_COUNT, f"{what} count {n} does not fit the {len(self.buf)}-byte frame")
        return n

    def skip(self, n: int, what: str) -> None:
        self.need(n, what)
        self.pos += n

    def cstring(self, what: str) -> None:
        end = bytes(self.buf[self.pos:]).find(b"\0")
        if end < 0:
            raise NatNetError(TRUNCATED, f"{what} is not NUL-terminated")
        self.pos += end + 1


def split_packet(data: bytes) -> tuple[int, memoryview]:
    """(message id, payload) of one datagram; NatNetError if the header does not match the datagram."""
    if len(data) < _HEADER.size:
        raise NatNetError(TRUNCATED, f"a {len(data)}-byte datagram has no NatNet header")
    message_id, size = _HEADER.unpack_from(data, 0)
    if size > len(data) - _HEADER.size:
        raise NatNetError(TRUNCATED, f"the header announces {size} bytes, the datagram holds {len(data) - 4}")
    return message_id, memoryview(data)[_HEADER.size:_HEADER.size + size]


def parse_frame_of_data(payload: memoryview | bytes, version: tuple[int, int]) -> FrameOfData:
    """Frame number and rigid bodies of a NAT_FRAMEOFDATA payload (bitstream 3.0 or later)."""
    r = _Reader(memoryview(payload))
    sized = version >= (4, 1)  # 4.1 added a byte count after every section count
    frame_number = r.int32("the frame number")

    n_sets = r.count("marker set", 5)
    if sized:
        r.skip(r.int32("the marker-set byte count"), "the marker sets")
    else:
        for _ in range(n_sets):
            r.cstring("a marker set name")
            r.skip(12 * r.count("marker", 12), "a marker set's markers")

    n_other = r.count("unlabeled marker", 12)
    if sized:
        r.skip(r.int32("the unlabeled-marker byte count"), "the unlabeled markers")
    else:
        r.skip(12 * n_other, "the unlabeled markers")

    n_bodies = r.count("rigid body", RIGID_BODY_BYTES)
    if sized:
        n_bytes = r.int32("the rigid-body byte count")
        if n_bytes != n_bodies * RIGID_BODY_BYTES:
            raise NatNetError(BAD_SIZE, f"{n_bodies} rigid bodies announced in {n_bytes} bytes, "
                                        f"not {n_bodies * RIGID_BODY_BYTES}")
    r.need(n_bodies * RIGID_BODY_BYTES, "the rigid bodies")
    bodies = []
    for _ in range(n_bodies):
        rb_id, px, py, pz, qx, qy, qz, qw, err, params = _RIGID_BODY.unpack_from(r.buf, r.pos)
        r.pos += RIGID_BODY_BYTES
        bodies.append(RigidBody(rb_id, (px, py, pz), (qx, qy, qz, qw), err, bool(params & 0x01)))
    return FrameOfData(frame_number, bodies)


def connect_request(version: tuple[int, int]) -> bytes:
    """NAT_CONNECT as the NatNet SDK's client sends it: 270 bytes, "Ping" as the name, the wanted bitstream version
    in bytes 265-268, and a trailing NUL."""
    body = bytearray(270)
    body[0:4] = b"Ping"
    body[265:269] = bytes((version[0], version[1], 0, 0))
    body += b"\0"
    return _HEADER.pack(NAT_CONNECT, len(body)) + bytes(body)


def keepalive_request() -> bytes:
    return _HEADER.pack(NAT_KEEPALIVE, 1) + b"\0"


def parse_server_info(payload: memoryview | bytes) -> tuple[str, tuple[int, int]]:
    """(application name, NatNet bitstream version) of a NAT_SERVERINFO payload."""
    if len(payload) < 264:
        raise NatNetError(TRUNCATED, f"server info of {len(payload)} bytes, expected at least 264")
    name = bytes(payload[:256]).split(b"\0", 1)[0].decode(errors="replace")
    return name, (payload[260], payload[261])


class NatNetSourceConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    mode: Literal["multicast", "unicast"] = "multicast"
    server_address: str = Field("127.0.0.1", description="Motive's host (connect requests and keep-alives)")
    local_address: str = Field("0.0.0.0", description="local interface to bind and to join the group on")
    multicast_group: str = "239.255.42.99"
    command_port: int = Field(1510, ge=1, le=65535, description="Motive's command port")
    data_port: int = Field(1511, ge=1, le=65535, description="Motive's multicast data port")
    unicast_local_port: int = Field(0, ge=0, le=65535, description="our port in unicast (0 = any free one)")
    rigid_body_id: int = Field(1, description="Motive's streaming id of the Go2 body's rigid body")
    natnet_version: str = Field("4.1", description="bitstream version until Motive's server info says otherwise")
    up_axis: Literal["y", "z"] = Field("y", description="Motive's up axis setting (its default is y)")
    base_in_rigid_body_position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_in_rigid_body_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    latency_s: float = Field(0.008, ge=0.0, le=1.0, description="capture-to-receive latency (about 8 ms)")
    keepalive_s: float = Field(1.0, gt=0.0, description="period of keep-alives and connect retries")

    @field_validator("natnet_version")
    @classmethod
    def _version(cls, value: str) -> str:
        try:
            version = parse_version(value)
        except ValueError:
            raise ValueError(f"{value!r} is not a version like 4.1") from None
        if version < (3, 0):
            raise ValueError(f"bitstream {value} is older than 3.0, which this client does not parse")
        return value


class NatNetSource:
    source_enum = msgs.BasePose.SOURCE_MOCAP

    def __init__(self, cfg: NatNetSourceConfig, emit: Emit):
        self.cfg = cfg
        self._emit = emit
        self.version = parse_version(cfg.natnet_version)
        self.server_name = ""
        self.skipped = dict.fromkeys(SKIP_REASONS, 0)
        self.frames = 0
        self.accepted = 0
        self.handler_errors = 0
        self._last_frame: int | None = None
        self._latency_ns = int(round(cfg.latency_s * 1e9))
        axes = Y_UP_TO_TASK if cfg.up_axis == "y" else np.eye(3)
        self._axes = axes
        self._rb_base = transform(rpy_to_matrix(*np.deg2rad(cfg.base_in_rigid_body_rpy_deg)),
                                  np.asarray(cfg.base_in_rigid_body_position_m))
        self._rl = RateLimitedLog(log, interval_s=1.0)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._command_sock: socket.socket | None = None
        self._data_sock: socket.socket | None = None
        self._got_server_info = False

    # --- the pure part: one datagram -> maybe one measurement ----------------------------------------------------
    def handle_datagram(self, data: bytes, receive_ns: int) -> PoseMeasurement | None:
        try:
            message_id, payload = split_packet(data)
            if message_id == NAT_SERVERINFO:
                self._on_server_info(payload)
                return None
            if message_id != NAT_FRAMEOFDATA:
                raise NatNetError(OTHER_MESSAGE, f"message id {message_id} is not used")
            frame = parse_frame_of_data(payload, self.version)
            self.frames += 1
            return self._measurement(frame, receive_ns)
        except NatNetError as exc:
            self.skipped[exc.reason] += 1
            if exc.reason != OTHER_MESSAGE:
                self._rl.warning(exc.reason, "skipped a NatNet packet: %s", exc)
            return None

    def _on_server_info(self, payload) -> None:
        name, version = parse_server_info(payload)
        self.server_name = name
        if version < (3, 0):
            raise NatNetError(UNSUPPORTED_VERSION, f"{name} streams NatNet {version[0]}.{version[1]}; set Motive's "
                                                   "bitstream to 3.0 or later")
        if version != self.version or not self._got_server_info:
            log.info("NatNet server %r streams bitstream %d.%d", name, *version)
        self.version = version
        self._got_server_info = True

    def _measurement(self, frame: FrameOfData, receive_ns: int) -> PoseMeasurement | None:
        if self._last_frame is not None and 0 <= self._last_frame - frame.frame_number < 100:
            # Reordered or duplicated datagram (a big step back is Motive restarting, taken as new).
            raise NatNetError(STALE_FRAME, f"frame {frame.frame_number} after {self._last_frame}")
        self._last_frame = frame.frame_number
        body = next((b for b in frame.rigid_bodies if b.id == self.cfg.rigid_body_id), None)
        if body is None:
            ids = [b.id for b in frame.rigid_bodies]
            raise NatNetError(RIGID_BODY_MISSING, f"rigid body {self.cfg.rigid_body_id} is not in the frame "
                                                  f"(ids {ids}); set natnet.rigid_body_id to Motive's streaming id")
        if not body.tracking_valid:
            raise NatNetError(TRACKING_LOST, f"Motive lost track of rigid body {body.id}")
        values = (*body.position, *body.quat_xyzw)
        if not all(math.isfinite(v) for v in values):
            raise NatNetError(NON_FINITE, f"rigid body {body.id} holds a NaN or infinity")
        qx, qy, qz, qw = body.quat_xyzw
        if abs(math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw) - 1.0) > 0.01:
            raise NatNetError(BAD_QUATERNION, f"rigid body {body.id} has a quaternion of norm "
                                              f"{math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw):.3f}")
        axes = self._axes
        rot = axes @ quat_to_matrix(np.array([qw, qx, qy, qz])) @ axes.T
        task_base = transform(rot, axes @ np.asarray(body.position)) @ self._rb_base
        self.accepted += 1
        return PoseMeasurement(stamp_ns=receive_ns - self._latency_ns, position_m=task_base[:3, 3].copy(),
                               orientation_wxyz=matrix_to_quat(task_base[:3, :3]))

    # --- sockets ------------------------------------------------------------------------------------------------
    def start(self) -> None:
        cfg = self.cfg
        try:
            cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
            cmd.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            cmd.bind((cfg.local_address, cfg.unicast_local_port if cfg.mode == "unicast" else 0))
            self._command_sock = cmd
            if cfg.mode == "multicast":
                data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
                data.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                data.bind(("", cfg.data_port))
                membership = socket.inet_aton(cfg.multicast_group) + socket.inet_aton(cfg.local_address)
                data.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
                self._data_sock = data
        except OSError as exc:
            self._close_sockets()
            from umi_core.compose import ComposeError

            raise ComposeError(
                f"natnet: cannot open the {cfg.mode} socket(s) on {cfg.local_address} ({exc.strerror}); check "
                "natnet.local_address, natnet.multicast_group and the ports") from None
        self._thread = threading.Thread(target=self._run, name="odom-natnet", daemon=True)
        self._thread.start()
        where = (f"{cfg.multicast_group}:{cfg.data_port}" if cfg.mode == "multicast"
                 else f"{cfg.local_address}:{self.local_port}")
        log.info("NatNet %s client on %s, server %s:%d, rigid body %d", cfg.mode, where, cfg.server_address,
                 cfg.command_port, cfg.rigid_body_id)

    @property
    def local_port(self) -> int:
        return self._command_sock.getsockname()[1] if self._command_sock is not None else 0

    def _send_requests(self) -> None:
        server = (self.cfg.server_address, self.cfg.command_port)
        try:
            if not self._got_server_info:
                self._command_sock.sendto(connect_request(self.version), server)
            elif self.cfg.mode == "unicast":
                self._command_sock.sendto(keepalive_request(), server)
        except OSError as exc:  # no route yet (cable out, Motive down): keep trying
            self._rl.warning("send", "NatNet request to %s:%d failed: %s", *server, exc)

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        for sock in (self._command_sock, self._data_sock):
            if sock is not None:
                sel.register(sock, selectors.EVENT_READ)
        next_request_s = 0.0
        try:
            while not self._stop.is_set():
                now_s = time.monotonic()
                if now_s >= next_request_s:
                    self._send_requests()
                    next_request_s = now_s + self.cfg.keepalive_s
                for key, _ in sel.select(timeout=min(0.2, self.cfg.keepalive_s)):
                    try:
                        data = key.fileobj.recv(65536)
                    except OSError:
                        continue  # e.g. ICMP port unreachable from a previous send, reported on the next recv
                    try:
                        m = self.handle_datagram(data, time.time_ns())
                        if m is not None:
                            self._emit(m)
                    except Exception as exc:  # a bug on one datagram must not end the receive loop
                        self.handler_errors += 1
                        self._rl.warning("handler", "handling a NatNet datagram failed: %r", exc)
        except Exception:
            if not self._stop.is_set():
                log.exception("the NatNet receive loop failed")
        finally:
            sel.close()

    def _close_sockets(self) -> None:
        for sock in (self._command_sock, self._data_sock):
            if sock is not None:
                sock.close()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._close_sockets()

    def metrics(self) -> dict[str, float]:
        out = {f"natnet_{r}": n for r, n in self.skipped.items()}
        out.update(natnet_frames=self.frames, natnet_accepted=self.accepted, natnet_handler_errors=self.handler_errors,
                   natnet_version_major=self.version[0], natnet_version_minor=self.version[1])
        return out
