"""``umi bench bus``: round trip of a JointState-size message, typed layer vs raw zenoh-python, side by side.

Two processes on loopback with the same session config (peer mode, the pong process listens, the ping
process connects). The ping process sends, the pong process echoes from its subscriber callback, the ping
process times the round trip. Typed and raw rounds alternate one by one within one run (in a shuffled order
per pair), so both see the same machine load: on a shared 2-core VM the round trip drifts by several times
over seconds, and only interleaving keeps that drift out of the ratio.

The typed path does everything a service's traffic does: header fill, finiteness check and
serialisation on publish; schema check, decoding, finiteness check, statistics and clock-offset lookup on
receive; in both directions. Two more paths split its cost: "protobuf" (raw plus decode and encode) and
"checked" (that plus the typed layer's schema check and finiteness scan, without header or statistics).
"""

from __future__ import annotations

import os
import random
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass

import numpy as np
import zenoh

from umi_core import msgs
from umi_core.bus import Bus, zenoh_config
from umi_core.checks import wire_check_parts
from umi_core.streams import CONTROL, stream

PING_ROBOT, PONG_ROBOT = "bench-ping", "bench-pong"
RAW_PING_KEY, RAW_PONG_KEY = f"umi/{PING_ROBOT}/raw", f"umi/{PONG_ROBOT}/raw"
PB_PING_KEY, PB_PONG_KEY = f"umi/{PING_ROBOT}/pb", f"umi/{PONG_ROBOT}/pb"
CHK_PING_KEY, CHK_PONG_KEY = f"umi/{PING_ROBOT}/checked", f"umi/{PONG_ROBOT}/checked"
# The typed layer's own checks of a joint state, used as it uses them, for the "checked" path.
_SCAN, _WALK, _DOUBLES_ONLY = wire_check_parts(msgs.JointState.DESCRIPTOR, skip_header=True)
_ENCODING = zenoh.Encoding(stream("joints/state").encoding)


def joint_state_sample(seed: int = 0) -> msgs.JointState:
    """A JointState as the robot publishes it: 18 joints, IMU, 4 feet, with sensor-noise-like values (full
    mantissas, as measurements have; round numbers would make the byte-level finiteness scan look cheaper)."""
    rng = np.random.default_rng(seed)
    m = msgs.JointState(joint_order_crc32=0x12345678, gripper_width_m=float(rng.uniform(0.0, 0.08)))
    m.position_rad.extend(rng.uniform(-1.5, 1.5, 18).tolist())
    m.velocity_radps.extend(rng.normal(0.0, 1.0, 18).tolist())
    m.effort_nm.extend(rng.normal(0.0, 8.0, 18).tolist())
    m.imu.orientation.w = 1.0
    m.imu.angular_velocity_radps.x = float(rng.normal(0.0, 0.01))
    m.imu.linear_acceleration_mps2.z = float(9.81 + rng.normal(0.0, 0.05))
    m.foot_contact.extend([True, True, False, True])
    m.foot_force_n.extend(rng.uniform(30.0, 50.0, 4).tolist())
    m.header.stamp_ns = time.time_ns()
    return m


def _raw_publisher(session: zenoh.Session, key: str, encoding: zenoh.Encoding | None = None) -> zenoh.Publisher:
    # The same QoS as the typed joints/state publisher, so only the typed layer differs.
    return session.declare_publisher(
        key,
        encoding=encoding,
        congestion_control=zenoh.CongestionControl.DROP,
        priority=getattr(zenoh.Priority, CONTROL.priority.value),
        express=CONTROL.express,
        reliability=zenoh.Reliability.RELIABLE,
    )


def pong(listen: str) -> None:
    """Echo server (run in its own process): typed echo and raw echo on separate keys."""
    bus = Bus(zenoh_config(mode="peer", listen=[listen]), robot=PONG_ROBOT, source="bench-pong")
    typed_out = bus.publisher("joints/state")
    raw_out = _raw_publisher(bus.session, RAW_PONG_KEY)
    bus.subscriber("joints/state", callback=typed_out.publish, robot=PING_ROBOT)
    raw_in = bus.session.declare_subscriber(RAW_PING_KEY, lambda s: raw_out.put(s.payload))
    pb_out = _raw_publisher(bus.session, PB_PONG_KEY)

    def pb_echo(sample: zenoh.Sample) -> None:
        m = msgs.JointState()
        m.ParseFromString(sample.payload.to_bytes())
        pb_out.put(m.SerializeToString())

    pb_in = bus.session.declare_subscriber(PB_PING_KEY, pb_echo)
    chk_out = _raw_publisher(bus.session, CHK_PONG_KEY, _ENCODING)

    def checked_echo(sample: zenoh.Sample) -> None:
        m = _checked_receive(sample)
        if m is not None:
            _checked_send(chk_out, m)

    chk_in = bus.session.declare_subscriber(CHK_PING_KEY, checked_echo)
    print("ready", flush=True)
    sys.stdin.read()  # until the parent closes our stdin
    for sub in (raw_in, pb_in, chk_in):
        sub.undeclare()
    bus.close()


def _checked_send(pub: zenoh.Publisher, m: msgs.JointState) -> None:
    payload = m.SerializeToString()
    if not _SCAN(payload, _DOUBLES_ONLY) or _WALK(m):
        pub.put(payload)


def _checked_receive(sample: zenoh.Sample) -> msgs.JointState | None:
    """Protobuf plus the typed layer's schema and finiteness checks; no header, no statistics."""
    if sample.encoding != _ENCODING:
        return None
    payload = sample.payload.to_bytes()
    m = msgs.JointState()
    m.ParseFromString(payload)
    return None if _SCAN(payload, _DOUBLES_ONLY) and not _WALK(m) else m


@dataclass
class BusBenchResult:
    typed_p50_us: float
    typed_p99_us: float
    raw_p50_us: float
    raw_p99_us: float
    ratio_p50: float
    ratio_p99: float
    # Raw zenoh plus protobuf decode/encode in the callbacks, nothing else: the floor of any layer that hands
    # decoded messages to Python, so typed / protobuf is what our own checks and statistics cost.
    protobuf_p50_us: float
    protobuf_p99_us: float
    ratio_p50_vs_protobuf: float
    # Protobuf plus the schema check and the finiteness scan the typed layer runs, nothing else (no header
    # fill, no statistics): checked / raw is the least a layer with the checks can cost.
    checked_p50_us: float
    checked_p99_us: float
    ratio_p50_checked: float
    rounds_each: int
    message_bytes: int


def run_bus_bench(rounds: int = 2000, warmup: int = 200, port: int | None = None,
                  progress=None) -> BusBenchResult:
    port = port or free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    child = subprocess.Popen(
        [sys.executable, "-m", "umi_core.bench", "pong", endpoint],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env={**os.environ, "UMI_NETEM": ""},
    )
    try:
        if child.stdout.readline().strip() != "ready":
            raise RuntimeError("the pong process of the benchmark did not start")
        bus = Bus(zenoh_config(mode="peer", connect=[endpoint]), robot=PING_ROBOT, source="bench-ping")
        try:
            return _ping(bus, rounds, warmup, progress)
        finally:
            bus.close()
    finally:
        child.stdin.close()
        try:
            child.wait(timeout=10)
        except subprocess.TimeoutExpired:
            child.kill()


def _ping(bus: Bus, rounds: int, warmup: int, progress) -> BusBenchResult:
    got = threading.Event()
    typed_out = bus.publisher("joints/state")
    bus.subscriber("joints/state", callback=lambda _m: got.set(), robot=PONG_ROBOT)
    raw_out = _raw_publisher(bus.session, RAW_PING_KEY)
    raw_in = bus.session.declare_subscriber(RAW_PONG_KEY, lambda _s: got.set())
    pb_out = _raw_publisher(bus.session, PB_PING_KEY)

    def pb_back(sample: zenoh.Sample) -> None:
        msgs.JointState().ParseFromString(sample.payload.to_bytes())
        got.set()

    pb_in = bus.session.declare_subscriber(PB_PONG_KEY, pb_back)
    chk_out = _raw_publisher(bus.session, CHK_PING_KEY, _ENCODING)
    chk_in = bus.session.declare_subscriber(CHK_PONG_KEY, lambda s: _checked_receive(s) is not None and got.set())
    msg = joint_state_sample()
    typed_out.publish(msg)  # fills the header, so the raw payload below has the typed message's exact size
    payload = msg.SerializeToString()
    sends = {"typed": lambda: typed_out.publish(msg), "raw": lambda: raw_out.put(payload),
             "protobuf": lambda: pb_out.put(msg.SerializeToString()), "checked": lambda: _checked_send(chk_out, msg)}

    def round_trip(path: str) -> float | None:
        got.clear()
        t0 = time.perf_counter_ns()
        sends[path]()
        if not got.wait(1.0):
            return None
        return (time.perf_counter_ns() - t0) / 1e3

    # Wait until every echo path answers (discovery between the two sessions takes a moment).
    deadline = time.monotonic() + 10.0
    while any(round_trip(path) is None for path in sends):
        if time.monotonic() > deadline:
            raise RuntimeError("no echo from the pong process within 10 s")
    paths = list(sends)
    for i in range(warmup):
        round_trip(paths[i % len(paths)])
    rtt_us: dict[str, list[float]] = {path: [] for path in paths}
    rng = random.Random(0)
    for i in range(rounds):
        rng.shuffle(paths)  # no path always runs right after another
        for path in paths:
            rtt = round_trip(path)
            if rtt is not None:
                rtt_us[path].append(rtt)
        if progress is not None and (i + 1) % 100 == 0:
            progress(i + 1, rounds)
    for sub in (raw_in, pb_in, chk_in):
        sub.undeclare()
    p50, p99 = ({path: float(np.percentile(v, q)) for path, v in rtt_us.items()} for q in (50, 99))
    return BusBenchResult(
        typed_p50_us=p50["typed"], typed_p99_us=p99["typed"], raw_p50_us=p50["raw"], raw_p99_us=p99["raw"],
        ratio_p50=p50["typed"] / p50["raw"], ratio_p99=p99["typed"] / p99["raw"],
        protobuf_p50_us=p50["protobuf"], protobuf_p99_us=p99["protobuf"],
        ratio_p50_vs_protobuf=p50["typed"] / p50["protobuf"],
        checked_p50_us=p50["checked"], checked_p99_us=p99["checked"], ratio_p50_checked=p50["checked"] / p50["raw"],
        rounds_each=min(len(v) for v in rtt_us.values()), message_bytes=len(payload),
    )


def free_port() -> int:
    """A TCP port free on loopback right now (for a listener the caller opens at once)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "pong":
        pong(sys.argv[2])
    else:
        print("usage: python -m umi_core.bench pong ENDPOINT  (started by `umi bench bus`)", file=sys.stderr)
        sys.exit(2)


__all__ = ["BusBenchResult", "asdict", "run_bus_bench"]
