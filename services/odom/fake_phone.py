"""Play the iPhoneVIO app for bring-up without a phone: ``python -m umi_odom.fake_phone [--url http://ROBOT:5555]``.

Connects as the app does (Socket.IO client, long-polling then WebSocket, default namespace) and sends "update"
events in the app's format: base64 of 16 float32 (the 4x4 ARKit camera transform, column-major) + one float64
(ARKit timestamp = this machine's monotonic clock, like the phone's uptime). The phone walks a 0.5 m circle 1.2 m
above the floor, so ``umi topic echo odom/pose`` shows the robot base going round.
"""

from __future__ import annotations

import argparse
import base64
import math
import struct
import time

import numpy as np

from umi_odom.geometry import rpy_to_matrix, transform


def encode_arkit_payload(ar_phone: np.ndarray, stamp_s: float) -> str:
    """The app's payload for a 4x4 ARKit camera transform (written column by column, as simd_float4x4 is stored)."""
    columns = np.asarray(ar_phone, dtype=np.float32).T.reshape(-1)
    return base64.b64encode(struct.pack("<16fd", *columns.tolist(), stamp_s)).decode()


def circling_phone(t_s: float) -> np.ndarray:
    """ARKit camera pose: a 0.5 m circle in ARKit's horizontal x-z plane, 1.2 m up, turning with the path."""
    angle = 0.3 * t_s
    return transform(rpy_to_matrix(0.0, angle, 0.0), np.array([0.5 * math.sin(angle), 1.2, 0.5 * math.cos(angle)]))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m umi_odom.fake_phone", description=__doc__.splitlines()[0])
    parser.add_argument("--url", default="http://127.0.0.1:5555", help="the odom service's Socket.IO server")
    parser.add_argument("--rate-hz", type=float, default=60.0, help="updates per second (ARKit: 60)")
    parser.add_argument("--seconds", type=float, default=0.0, help="stop after this long (0 = until Ctrl-C)")
    args = parser.parse_args(argv)
    import socketio

    client = socketio.Client(reconnection=True)
    client.connect(args.url)
    print(f"connected to {args.url} over {client.transport()}; sending {args.rate_hz:g} Hz, Ctrl-C stops")
    start = time.monotonic()
    sent = 0
    try:
        while not args.seconds or time.monotonic() - start < args.seconds:
            now = time.monotonic()
            client.emit("update", encode_arkit_payload(circling_phone(now - start), now))
            sent += 1
            time.sleep(max(0.0, start + sent / args.rate_hz - time.monotonic()))
    except KeyboardInterrupt:
        pass
    finally:
        client.disconnect()
    print(f"sent {sent} updates")


if __name__ == "__main__":
    main()
