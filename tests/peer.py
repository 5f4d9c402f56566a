"""A bus peer in its own process, driven by the tests (real Zenoh over loopback).

    peer.py samples LISTEN ROBOT            publish every sample message once per 50 ms, until stdin closes
    peer.py bad LISTEN ROBOT                publish good JointStates interleaved with bad payloads
    peer.py rate LISTEN ROBOT HZ            publish JointState at HZ through the typed layer (netem from env)
"""

from __future__ import annotations

import sys
import threading
import time

import zenoh

sys.path.insert(0, __file__.rsplit("/", 1)[0])

from helpers import sample_messages, stream_params  # noqa: E402

from umi_core import msgs  # noqa: E402
from umi_core.bus import Bus, zenoh_config  # noqa: E402
from umi_core.streams import STREAMS  # noqa: E402


def until_stdin_closes() -> threading.Event:
    done = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    return done


def main() -> None:
    mode, listen, robot = sys.argv[1:4]
    bus = Bus(zenoh_config(mode="peer", listen=[listen]), robot=robot, source=f"peer-{mode}")
    done = until_stdin_closes()
    print("ready", flush=True)
    if mode == "samples":
        samples = sample_messages()
        pubs = {name: bus.publisher(name, **stream_params(name)) for name in samples}
        while not done.wait(0.05):
            for name, pub in pubs.items():
                msg = type(samples[name])()
                msg.CopyFrom(samples[name])
                pub.publish(msg)
    elif mode == "bad":
        good = bus.publisher("joints/state")
        key = good.key
        raw = bus.session.declare_publisher(key, encoding=zenoh.Encoding(STREAMS["joints/state"].encoding))
        wrong_schema = bus.session.declare_publisher(key, encoding=zenoh.Encoding(STREAMS["odom/pose"].encoding))
        nan_msg = msgs.JointState()
        nan_msg.position_rad.extend([0.0] * 17 + [float("nan")])
        inf_msg = msgs.JointState()
        inf_msg.imu.orientation.w = float("inf")
        while not done.wait(0.01):
            good.publish(sample_messages()["joints/state"])
            raw.put(b"\xff\xff\xff\xff not a protobuf")  # undecodable
            raw.put(nan_msg.SerializeToString())  # bypasses the publisher's own check
            raw.put(inf_msg.SerializeToString())
            wrong_schema.put(sample_messages()["odom/pose"].SerializeToString())
            bus.session.put(key, b"plain text", encoding=zenoh.Encoding.TEXT_PLAIN)
    elif mode == "rate":
        period_s = 1.0 / float(sys.argv[4])
        pub = bus.publisher("joints/state")
        msg = sample_messages()["joints/state"]
        next_s = time.monotonic()
        while not done.is_set():
            pub.publish(msg)
            next_s += period_s
            time.sleep(max(0.0, next_s - time.monotonic()))
    else:
        raise SystemExit(f"unknown mode {mode}")
    bus.close()


if __name__ == "__main__":
    main()
