"""A small OptiTrack Motive emulator: real NatNet 3.x/4.x datagrams over UDP, written from the bitstream layout
(not from umi_odom's parser, which it tests).

- answers NAT_CONNECT on its command port with NAT_SERVERINFO and then streams NAT_FRAMEOFDATA to that address
  (unicast), and/or to a multicast group;
- a frame holds marker sets, legacy unlabeled markers, rigid bodies, (no) skeletons / assets, labeled markers,
  (no) force plates / devices and the timing suffix, each section as its bitstream version lays it out;
- every ``garbage_every``-th datagram is malformed (truncated, lying counts, random bytes) to check they are skipped.

Run by hand: ``python tests/odom_natnet_emulator.py --command-port 1510 --multicast`` streams a circling body.
"""

from __future__ import annotations

import argparse
import math
import socket
import struct
import threading
import time
from dataclasses import dataclass

NAT_CONNECT, NAT_SERVERINFO, NAT_FRAMEOFDATA, NAT_KEEPALIVE = 0, 1, 7, 10


@dataclass
class Body:
    id: int
    position: tuple[float, float, float]  # Motive world (y up by default), m
    quat_xyzw: tuple[float, float, float, float]
    error_m: float = 0.0002
    valid: bool = True


def _sized(version: tuple[int, int], count: int, body: bytes) -> bytes:
    """A section: its count, then (bitstream >= 4.1) its size in bytes, then its content."""
    head = struct.pack("<i", count)
    if version >= (4, 1):
        head += struct.pack("<i", len(body))
    return head + body


def frame_payload(frame_number: int, bodies: list[Body], version: tuple[int, int] = (4, 1),
                  marker_sets: dict[str, list[tuple[float, float, float]]] | None = None,
                  unlabeled: list[tuple[float, float, float]] | None = None, timestamp_s: float = 0.0) -> bytes:
    marker_sets = marker_sets if marker_sets is not None else {"go2": [(0.1, 0.3, 0.0), (0.2, 0.3, 0.1)]}
    unlabeled = unlabeled if unlabeled is not None else [(1.0, 0.01, 2.0)]
    out = struct.pack("<i", frame_number)
    sets = b"".join(name.encode() + b"\0" + struct.pack("<i", len(ms)) + b"".join(struct.pack("<3f", *p) for p in ms)
                    for name, ms in marker_sets.items())
    out += _sized(version, len(marker_sets), sets)
    out += _sized(version, len(unlabeled), b"".join(struct.pack("<3f", *p) for p in unlabeled))
    rbs = b"".join(struct.pack("<i3f4ffh", b.id, *b.position, *b.quat_xyzw, b.error_m, 1 if b.valid else 0)
                   for b in bodies)
    out += _sized(version, len(bodies), rbs)
    out += _sized(version, 0, b"")  # skeletons
    if version >= (4, 1):
        out += _sized(version, 0, b"")  # assets (new in 4.1)
    # Labeled markers: id, pos, size, params int16, residual float (3.0+), one per unlabeled marker.
    labeled = b"".join(struct.pack("<i3ffhf", 0x10000 + i, *p, 0.014, 0, 0.0001) for i, p in enumerate(unlabeled))
    out += _sized(version, len(unlabeled), labeled)
    out += _sized(version, 0, b"")  # force plates
    out += _sized(version, 0, b"")  # devices
    # Suffix: timecode, timecode sub, timestamp (double), camera mid-exposure / data received / transmit stamps
    # (uint64 ticks), 4.1: precision timestamp seconds + fraction; params int16; end of data int32.
    ticks = int(timestamp_s * 1e7)
    out += struct.pack("<IIdQQQ", 0, 0, timestamp_s, ticks, ticks + 20_000, ticks + 30_000)
    if version >= (4, 1):
        out += struct.pack("<II", int(timestamp_s), 0)
    out += struct.pack("<hi", 0, 0)
    return out


def packet(message_id: int, payload: bytes) -> bytes:
    return struct.pack("<HH", message_id, len(payload)) + payload


def frame_packet(frame_number: int, bodies: list[Body], version: tuple[int, int] = (4, 1), **kw) -> bytes:
    return packet(NAT_FRAMEOFDATA, frame_payload(frame_number, bodies, version, **kw))


def server_info_packet(version: tuple[int, int], name: str = "Motive") -> bytes:
    body = name.encode().ljust(256, b"\0") + bytes((3, 1, 0, 0)) + bytes((version[0], version[1], 0, 0))
    # Connection info of 4.x servers: high-resolution clock frequency, data port, multicast flag and group.
    body += struct.pack("<QH?4B", 10_000_000, 1511, True, 239, 255, 42, 99)
    return packet(NAT_SERVERINFO, body)


def garbage_packets(version: tuple[int, int]) -> list[bytes]:
    """One of each kind of malformed datagram a network or a buggy peer can produce."""
    good = frame_packet(1, [Body(1, (0.0, 0.3, 0.0), (0.0, 0.0, 0.0, 1.0))], version)
    lying_count = bytearray(good)
    struct.pack_into("<i", lying_count, 8, 50_000)  # marker-set count far beyond the datagram
    return [
        b"\x07",  # shorter than a header
        good[:40],  # header says more than the datagram holds
        packet(NAT_FRAMEOFDATA, good[4:30]),  # consistent header, frame cut inside the marker sets
        bytes(lying_count),
        packet(NAT_FRAMEOFDATA, b"\xff" * 64),  # negative counts
        packet(55, b"unknown message"),
    ]


def circling_body(t_s: float, body_id: int = 1) -> Body:
    """The robot's rigid body driving a 0.5 m circle at 0.3 m height (y up), heading along its path."""
    angle = 0.4 * t_s
    yaw = angle + math.pi / 2  # rotation about Motive's +y
    return Body(body_id, (0.5 * math.cos(angle), 0.3, -0.5 * math.sin(angle)),
                (0.0, math.sin(yaw / 2), 0.0, math.cos(yaw / 2)))


class NatNetEmulator:
    def __init__(self, version: tuple[int, int] = (4, 1), rate_hz: float = 120.0, body_id: int = 1,
                 multicast: tuple[str, int] | None = None, garbage_every: int = 0, host: str = "127.0.0.1",
                 command_port: int = 0):
        self.version = version
        self.rate_hz = rate_hz
        self.body_id = body_id
        self.multicast = multicast
        self.garbage_every = garbage_every
        self.cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.cmd.bind((host, command_port))
        self.cmd.settimeout(0.05)
        self.command_port = self.cmd.getsockname()[1]
        self.out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if multicast:
            self.out.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(host))
            self.out.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        self.clients: set[tuple[str, int]] = set()
        self.connects = 0
        self.keepalives = 0
        self.sent_frames = 0
        self.sent_garbage = 0
        self.truth: dict[int, Body] = {}  # frame number -> body sent in it
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._serve_commands, daemon=True),
                         threading.Thread(target=self._stream, daemon=True)]

    def start(self) -> NatNetEmulator:
        for t in self._threads:
            t.start()
        return self

    def _serve_commands(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.cmd.recvfrom(2048)
            except (TimeoutError, OSError):
                continue
            # Like Motive: in multicast mode a connect request is answered but does not add a unicast stream.
            if len(data) >= 4 and struct.unpack_from("<H", data)[0] == NAT_CONNECT:
                self.connects += 1
                if not self.multicast:
                    self.clients.add(addr)
                self.cmd.sendto(server_info_packet(self.version), addr)
            elif len(data) >= 4 and struct.unpack_from("<H", data)[0] == NAT_KEEPALIVE:
                self.keepalives += 1
                if not self.multicast:
                    self.clients.add(addr)

    def _send(self, datagram: bytes) -> None:
        targets = list(self.clients) + ([self.multicast] if self.multicast else [])
        for addr in targets:
            # Unicast goes out of the command socket: the client listens where its request came from.
            (self.out if addr == self.multicast else self.cmd).sendto(datagram, addr)

    def _stream(self) -> None:
        start = time.monotonic()
        frame = 0
        garbage = garbage_packets(self.version)
        while not self._stop.is_set():
            frame += 1
            t_s = time.monotonic() - start
            body = circling_body(t_s, self.body_id)
            other = Body(self.body_id + 1, (2.0, 1.0, 2.0), (0.0, 0.0, 0.0, 1.0))  # e.g. the gripper
            self.truth[frame] = body
            self._send(frame_packet(frame, [other, body], self.version, timestamp_s=t_s))
            self.sent_frames += 1
            if self.garbage_every and frame % self.garbage_every == 0:
                self._send(garbage[(frame // self.garbage_every) % len(garbage)])
                self.sent_garbage += 1
            time.sleep(max(0.0, start + frame / self.rate_hz - time.monotonic()))

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self.cmd.close()
        self.out.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--command-port", type=int, default=1510)
    parser.add_argument("--version", default="4.1")
    parser.add_argument("--multicast", action="store_true", help="also stream to 239.255.42.99:1511")
    args = parser.parse_args()
    major, minor = (int(v) for v in args.version.split("."))
    emu = NatNetEmulator((major, minor), command_port=args.command_port,
                         multicast=("239.255.42.99", 1511) if args.multicast else None).start()
    print(f"NatNet emulator on 127.0.0.1:{emu.command_port}, bitstream {args.version}; Ctrl-C stops it")
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        emu.stop()


if __name__ == "__main__":
    main()
