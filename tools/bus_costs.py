"""Hot-loop cost of the typed layer per operation, against raw zenoh-python (best of 7 x 2000 calls).

    .venv/bin/python tools/bus_costs.py

Complements `umi bench bus` (round trips between processes): this is the floor of what the typed layer adds
per message when caches are warm. Publisher and subscriber sit in different sessions, so a publish does not
run a local callback.
"""

from __future__ import annotations

import timeit

import zenoh

from umi_core.bench import free_port, joint_state_sample
from umi_core.bus import Bus, zenoh_config
from umi_core.checks import COMPILED, finite_check, wire_finite_check


class _Sample:
    """What a Zenoh subscriber callback receives, built once so that only our callback is timed."""

    def __init__(self, payload: bytes, encoding: str):
        self.encoding = zenoh.Encoding(encoding)
        self.payload = zenoh.ZBytes(payload)


def main() -> None:
    port = free_port()
    pub_bus = Bus(zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]), robot="costs", source="costs")
    sub_bus = Bus(zenoh_config(listen=[f"tcp/127.0.0.1:{free_port()}"]), robot="costs", source="costs")
    try:
        pub = pub_bus.publisher("joints/state")
        raw = pub_bus.session.declare_publisher("umi/costs/raw")
        msg = joint_state_sample()
        pub.publish(msg)
        payload = msg.SerializeToString()
        sub = sub_bus.subscriber("joints/state", callback=lambda _m: None)
        sample = _Sample(payload, pub.stream.encoding)
        walk = finite_check(msg.DESCRIPTOR)
        scan = wire_finite_check(msg.DESCRIPTOR, skip_header=True)
        cases = {
            "finiteness: field walk": lambda: walk(msg),
            "finiteness: byte scan": lambda: scan(msg, payload),
            "typed publish": lambda: pub.publish(msg),
            "raw put": lambda: raw.put(payload),
            "typed receive (callback)": lambda: sub._on_sample(sample),
        }
        print(f"JointState {len(payload)} B; best of 7 x 2000 calls; byte-level hot path "
              f"{'compiled (umi_core._wire)' if COMPILED else 'in Python (umi_core._wire not built)'}")
        for name, fn in cases.items():
            best_us = min(timeit.repeat(fn, number=2000, repeat=7)) / 2000 * 1e6
            print(f"  {name:26s} {best_us:6.2f} us")
    finally:
        sub_bus.close()
        pub_bus.close()


if __name__ == "__main__":
    main()
