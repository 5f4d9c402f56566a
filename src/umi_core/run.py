"""Run one service of a compose file in this process: ``python -m umi_core.run COMPOSE SERVICE [--set P=V]``.

The launcher starts every service this way; a person can too, e.g. to run one service under a debugger.
Exit codes: 0 clean stop, 78 configuration error (the launcher does not restart it), 1 crash.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading

from umi_core.compose import Compose, ComposeError, import_service_class, load, service_config
from umi_core.logutil import setup_logging
from umi_core.streams import UnknownStreamError

EXIT_CONFIG = 78  # EX_CONFIG from sysexits.h

log = logging.getLogger("umi.run")


def bus_for(compose: Compose, host: str, source: str):
    """The Bus of one process on ``host`` of ``compose``: its network section, its netem rules (+ $UMI_NETEM)."""
    from umi_core.bus import Bus, zenoh_config
    from umi_core.netem import Netem

    net = compose.network.hosts[host]
    config = zenoh_config(
        mode=net.mode,
        connect=net.connect,
        listen=net.listen,
        multicast_scouting=compose.network.multicast_scouting,
        extra=net.zenoh,
    )
    return Bus(config, robot=compose.robot, source=source, host=os.environ.get("UMI_HOST") or host,
               netem=Netem.from_env(compose.netem))


def apply_sched(sched) -> str:
    """Apply a compose `sched:` entry to this process (threads started later inherit it); returns what could not
    be applied, in one sentence ('' if everything was)."""
    problems = []
    if sched.cpus is not None:
        try:
            os.sched_setaffinity(0, sched.cpus)
        except (OSError, ValueError) as exc:
            problems.append(f"CPU affinity {sched.cpus} not applied ({exc})")
    if sched.realtime_priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(sched.realtime_priority))
        except (PermissionError, OSError) as exc:
            problems.append(f"SCHED_FIFO priority {sched.realtime_priority} not applied ({exc.strerror or exc}: "
                            "run as root or grant CAP_SYS_NICE)")
    return "; ".join(problems)


def _exit_on_stop(signum: int, frame) -> None:
    raise SystemExit(0)


def main(argv: list[str] | None = None) -> int:
    if threading.current_thread() is threading.main_thread():
        # Until the service's own handlers are installed (after its imports and construction: seconds with torch
        # or MuJoCo), SIGINT/SIGTERM end the process as a clean stop (0) rather than the default kill (-signum):
        # nothing has started that needs stopping. Raising here is safe: it unwinds, it takes no lock.
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, _exit_on_stop)
    parser = argparse.ArgumentParser(prog="python -m umi_core.run", description=__doc__.splitlines()[0])
    parser.add_argument("compose")
    parser.add_argument("service")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="SERVICE.PARAM=VALUE")
    args = parser.parse_args(argv)
    setup_logging()
    try:
        compose = load(args.compose, args.overrides, check_params=False)
        if args.service not in compose.services:
            raise ComposeError(f"{args.compose} has no service {args.service!r} ({', '.join(compose.services)})")
        cls = import_service_class(compose, args.service)
        cfg = service_config(compose, args.service)
    except ComposeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_CONFIG

    from umi_core.service import StatusReporter, install_signal_handlers

    spec = compose.services[args.service]
    sched_problem = apply_sched(spec.sched)  # before the session opens: Zenoh's threads inherit it
    bus = bus_for(compose, spec.host, source=args.service)
    try:
        service = cls(args.service, cfg, bus)
        if sched_problem:
            service.event(sched_problem)
        signals = install_signal_handlers(service)
    except BaseException:  # a stop or an error before the service runs: its session closes all the same
        bus.close()
        raise
    reporter = StatusReporter(service)
    reporter.start()
    code = 0
    try:
        service.run()
    except (ComposeError, UnknownStreamError) as exc:  # e.g. a stream name found unknown in setup()
        print(f"error: {exc}", file=sys.stderr)
        code = EXIT_CONFIG
    except Exception:
        log.exception("service %s crashed", args.service)
        code = 1
    finally:
        reporter.close()
        bus.close()
        signals.close()
    return code


if __name__ == "__main__":
    sys.exit(main())
