"""An embedded Zenoh router: ``python -m umi_core.router --listen tcp/127.0.0.1:7447 [--listen ...]``.

A Python Zenoh session in ``mode: router``, so no zenohd binary is needed. The launcher runs it as the child
named "router" on the host named in ``network.router.host``. Multicast scouting is off (endpoints are
explicit, as everywhere in our compose files); peers that connect to it are introduced to each other by
gossip and then talk directly. It runs until SIGINT or SIGTERM.

Exit codes: 0 clean stop, 78 cannot listen (a bad endpoint or a port in use: restarting would not help).
"""

from __future__ import annotations

import argparse
import logging
import re
import signal
import sys
import threading

from umi_core.logutil import setup_logging
from umi_core.signals import StopSignals

EXIT_CONFIG = 78  # as umi_core.run: the launcher does not restart a child that exits with it

log = logging.getLogger("umi.router")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m umi_core.router", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--listen",
        action="append",
        required=True,
        metavar="ENDPOINT",
        help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    parser.add_argument(
        "--zenoh",
        action="append",
        default=[],
        metavar="PATH=JSON5",
        help="extra Zenoh setting, e.g. transport/link/tx/lease=3000 (repeatable)",
    )
    args = parser.parse_args(argv)
    setup_logging()

    import json

    import zenoh

    from umi_core.bus import zenoh_config

    extra: dict[str, object] = {}
    for item in args.zenoh:
        path, sep, value = item.partition("=")
        if not sep:
            print(
                f"error: --zenoh {item!r} is not of the form PATH=JSON5 (e.g. transport/link/tx/lease=3000)",
                file=sys.stderr,
            )
            return EXIT_CONFIG
        try:
            extra[path] = json.loads(value)
        except ValueError:
            print(f"error: --zenoh {item!r}: {value!r} is not a JSON value (e.g. 3000, true, \"text\")",
                  file=sys.stderr)
            return EXIT_CONFIG

    stop = threading.Event()

    def _on_signal(signum: int) -> None:
        log.info("received %s, stopping", signal.Signals(signum).name)
        stop.set()

    with StopSignals(_on_signal):  # called from a thread of its own: see umi_core.signals
        config = zenoh_config(mode="router", listen=args.listen, multicast_scouting=False, extra=extra)
        try:
            session = zenoh.open(config)
        except zenoh.ZError as exc:  # e.g. "Address already in use"; its text spans several lines
            # Keep the OS reason, drop the Rust source locations that zenoh appends.
            reason = re.sub(r"\s+at \S+\.rs:\d+\.?", "", " ".join(str(exc).split()))
            print(f"error: the router cannot listen on {', '.join(args.listen)}: {reason}", file=sys.stderr)
            return EXIT_CONFIG
        log.info("router %s listening on %s", session.info.zid(), ", ".join(args.listen))
        try:
            stop.wait()
        finally:
            session.close()
    log.info("router stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
