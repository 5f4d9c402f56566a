"""Start a service, talk to it, SIGTERM it, and time its exit, many times: a hang on stop shows here, with every
thread's stack (faulthandler, on SIGABRT after --timeout-s).

    .venv/bin/python tools/stop_stress.py --runs 100 --parallel 3

It runs the steps of tests/test_service.py's stop test (a 100 Hz service that overruns now and then, a peer
subscribed to its status and state, a status query) outside pytest. Its throw-away predecessor found the
signal handler that waited for a lock its own thread held (umi_core.signals says how): one hang in ~240 runs
before the fix. The race is rare: this script, 200 runs of the tree before the fix (PYTHONPATH to its
umi_core, --parallel 2, this CPU VM), saw none, nor 200 runs after it.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from helpers import fixtures_env, start_service, wait_for  # noqa: E402

from umi_core.bus import Bus, zenoh_config  # noqa: E402


def one_run(k: int, folder: Path, timeout_s: float) -> tuple[str, float | str]:
    """('ok', seconds from SIGTERM to exit), ('exit N', seconds) or ('hang', the file with the stacks)."""
    robot = f"stress{k}"
    err = folder / f"{robot}.stderr.txt"
    env = fixtures_env(PYTHONFAULTHANDLER="1")
    with err.open("w") as err_file:
        proc, port = start_service(folder, "pinger", "runtime_fixtures:Pinger", robot,
                                   "{rate_hz: 100.0, slow_every: 50, busy_s: 0.05}", env=env,
                                   stdout=subprocess.DEVNULL, stderr=err_file)
        try:
            with Bus(zenoh_config(mode="peer", connect=[f"tcp/127.0.0.1:{port}"]), robot=robot) as bus:
                statuses = []
                bus.subscriber("svc/status", callback=statuses.append, name="pinger")
                ee = bus.subscriber("ee/state")
                wait_for(lambda: len(statuses) >= 3, 20.0, what="three status messages")
                wait_for(lambda: ee.latest, 5.0, what="a state")
                list(bus.session.get(f"umi/{robot}/svc/pinger/status", timeout=2.0))
                proc.send_signal(signal.SIGTERM)
                t0 = time.monotonic()
                try:
                    code = proc.wait(timeout=timeout_s)
                except subprocess.TimeoutExpired:
                    proc.send_signal(signal.SIGABRT)  # faulthandler writes every thread's stack to stderr
                    proc.wait(10)
                    return "hang", str(err)
                return ("ok" if code == 0 else f"exit {code}"), time.monotonic() - t0
        finally:
            if proc.poll() is None:
                proc.kill()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=100)
    parser.add_argument("--parallel", type=int, default=3, help="runs at once (load makes races likelier)")
    parser.add_argument("--timeout-s", type=float, default=10.0, help="a stop slower than this is a hang")
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="umi-stop-stress-"))
    results = []
    with concurrent.futures.ThreadPoolExecutor(args.parallel) as pool:
        for outcome, value in pool.map(lambda k: one_run(k, folder, args.timeout_s), range(args.runs)):
            results.append((outcome, value))
            if outcome != "ok":
                print(outcome, value, flush=True)
    exits = [v for o, v in results if o == "ok"]
    hangs = sum(o == "hang" for o, _ in results)
    print(f"{len(results)} runs: {len(exits)} clean stops (slowest {max(exits, default=0.0):.3f} s), "
          f"{hangs} hangs, {len(results) - len(exits) - hangs} other exits; stderr files in {folder}")
    return 1 if len(exits) < len(results) else 0


if __name__ == "__main__":
    sys.exit(main())
