"""The service runtime (one service per process via python -m umi_core.run) and the rate loop."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
from helpers import REPO_ROOT, fixtures_env, free_port, start_service, wait_for

from umi_core import msgs
from umi_core.bus import Bus, zenoh_config
from umi_core.service import GcWatch, RateLoop
from umi_core.signals import StopSignals

COMPOSE = """
name: t
robot: {robot}
network:
  hosts:
    local:
      mode: peer
      listen: [tcp/127.0.0.1:{port}]
netem: {netem}
services:
  pinger:
    host: local
    run: runtime_fixtures:Pinger
    params: {params}
  bad:
    host: local
    run: runtime_fixtures:BadStream
"""


def _compose(tmp_path, robot, port, params="{}", netem="[]"):
    path = tmp_path / "t.yaml"
    path.write_text(COMPOSE.format(robot=robot, port=port, params=params, netem=netem))
    return path


def _run(path, service, *extra):
    env = fixtures_env()
    return subprocess.Popen([sys.executable, "-m", "umi_core.run", str(path), service, *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=REPO_ROOT)


def test_a_stop_while_the_service_is_still_importing_is_a_clean_exit(tmp_path):
    """SIGTERM (umi down) or Ctrl-C before the service's handlers exist: exit 0 at once, not killed by the signal."""
    for sig in (signal.SIGTERM, signal.SIGINT):
        proc, _ = start_service(tmp_path, "slow", "slow_import_fixture:Never", "s0", "{}", env=fixtures_env(),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        try:
            assert proc.stderr.readline().strip() == "slow_import_fixture: importing"
            t0 = time.monotonic()
            proc.send_signal(sig)
            assert proc.wait(timeout=10) == 0, (sig, proc.returncode)
            assert time.monotonic() - t0 < 5.0  # it did not sit out the import's minute
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.communicate()


def test_service_announces_itself_reports_status_and_stops_cleanly(tmp_path):
    port = free_port()
    path = _compose(tmp_path, "s1", port, params="{rate_hz: 100.0, slow_every: 50, busy_s: 0.05}")
    proc = _run(path, "pinger", "--set", "pinger.gripper_width_m=0.07")
    statuses: list[msgs.ServiceStatus] = []
    alive: list[str] = []
    try:
        with Bus(zenoh_config(mode="peer", connect=[f"tcp/127.0.0.1:{port}"]), robot="s1") as bus:
            bus.session.liveliness().declare_subscriber(
                "umi/s1/svc/*", lambda s: alive.append(f"{s.kind}:{s.key_expr}"), history=True)
            bus.subscriber("svc/status", callback=statuses.append, name="pinger")
            ee = bus.subscriber("ee/state")
            wait_for(lambda: len(statuses) >= 3, 20.0, what="three status messages")
            # The override from the command line reached the service's config.
            assert wait_for(lambda: ee.latest, 5.0).gripper_width_m == pytest.approx(0.07)
            replies = list(bus.session.get("umi/s1/svc/pinger/status", timeout=2.0))
            assert replies and replies[0].ok is not None
            queried = msgs.ServiceStatus()
            queried.ParseFromString(replies[0].ok.payload.to_bytes())
            assert queried.name == "pinger" and queried.pid == proc.pid
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=10) == 0
            wait_for(lambda: any(a.startswith("SampleKind.DELETE") for a in alive), 5.0,
                     what="liveliness token withdrawn")
    finally:
        if proc.poll() is None:
            proc.kill()
    last_running = [s for s in statuses if s.state == msgs.ServiceStatus.STATE_RUNNING][-1]
    assert last_running.target_rate_hz == 100.0
    assert 60.0 < last_running.loop_rate_hz < 110.0  # coarse: the machine may be busy
    assert last_running.overruns >= 1  # a 50 ms sleep every 50 steps overruns a 10 ms period
    assert last_running.metrics["steps"] > 50
    assert last_running.metrics["gc_collections"] >= 0 and last_running.metrics["gc_pause_max_ms"] >= 0.0
    assert last_running.period_jitter_p99_ms >= last_running.period_jitter_p50_ms >= 0.0
    assert "SampleKind.PUT:umi/s1/svc/pinger" in alive
    assert statuses[-1].state == msgs.ServiceStatus.STATE_STOPPING


def test_unknown_stream_at_setup_is_a_config_error(tmp_path):
    proc = _run(_compose(tmp_path, "s2", free_port()), "bad")
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 78
    assert "unknown stream 'joints/commands'" in err


def test_bad_param_is_a_config_error_naming_the_field(tmp_path):
    proc = _run(_compose(tmp_path, "s3", free_port(), params="{rate_hz: fast}"), "pinger")
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 78
    assert "services.pinger.params.rate_hz" in err and err.count("\n") == 1, err


def test_rate_loop_keeps_absolute_deadlines_and_counts_overruns():
    loop = RateLoop(200.0)
    stop = threading.Event()
    start = time.monotonic()
    ticks = [loop.wait(stop) for _ in range(100)]
    elapsed = time.monotonic() - start
    indices = [t.index for t in ticks]
    # Deadlines are absolute: tick k is due at k periods, so the run lasts as long as its last index says,
    # whatever the wake-up lateness of single ticks (a busy machine may skip some: then indices jump).
    assert indices == sorted(set(indices)) and indices[0] == 0
    assert len(set(indices)) == 100 or loop.overruns > 0
    assert elapsed == pytest.approx(indices[-1] * 0.005, abs=0.05)
    assert all(t.now_s >= t.deadline_s for t in ticks)
    overruns_before = loop.overruns
    time.sleep(0.05)  # ten periods late: one overrun, and the missed ticks are skipped, not bunched up
    tick = loop.wait(stop)
    assert loop.overruns == overruns_before + 1
    assert tick.index >= indices[-1] + 9
    stop.set()
    assert loop.wait(stop) is None


def test_compose_netem_rule_delays_what_the_service_publishes(tmp_path):
    port = free_port()
    path = _compose(tmp_path, "s4", port, params="{rate_hz: 50.0}", netem="[{key: umi/*/ee/state, delay_ms: 30}]")
    proc = _run(path, "pinger")
    try:
        with Bus(zenoh_config(mode="peer", connect=[f"tcp/127.0.0.1:{port}"]), robot="s4") as bus:
            ee = bus.subscriber("ee/state")
            status = bus.subscriber("svc/status", name="pinger")
            wait_for(lambda: ee.stats.snapshot().latency_samples >= 50, 20.0, what="50 delayed ee/state samples")
            wait_for(lambda: status.latest, 5.0, what="a status")
            delayed, undelayed = ee.stats.snapshot(), status.stats.snapshot()
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)
    # The rule names ee/state only: its samples arrive 30 ms late, the service's status does not.
    assert 27.0 <= delayed.latency_p50_ms <= 33.0, delayed
    assert undelayed.latency_p50_ms < 10.0, undelayed


def test_trigger_loop_steps_on_the_trigger_and_on_a_missed_one():
    import threading
    import time as _time

    from umi_core.service import TriggerLoop

    trigger = threading.Event()
    loop = TriggerLoop(50.0, trigger)
    threading.Timer(0.005, trigger.set).start()
    assert loop.wait() is not None
    assert loop.overruns == 0  # woken by the trigger, not by the 30 ms timeout
    t0 = _time.monotonic()
    assert loop.wait() is not None and _time.monotonic() - t0 >= 0.025  # none came: steps after 1.5 periods
    assert loop.overruns == 1
    stop = threading.Event()
    stop.set()
    assert loop.wait(stop) is None



def test_trigger_loop_prepares_before_the_expected_trigger_and_not_after_it():
    import threading
    import time as _time

    from umi_core.service import TriggerLoop

    trigger = threading.Event()
    prepared: list[float] = []
    loop = TriggerLoop(50.0, trigger, prepare=lambda: prepared.append(_time.monotonic()), prepare_lead_s=0.005)
    trigger.set()
    first = loop.wait()
    assert first is not None and prepared == []  # no trigger seen before: nothing to expect yet
    threading.Timer(0.019, trigger.set).start()  # the next one one period (20 ms) later, a hair early
    assert loop.wait() is not None and loop.overruns == 0
    assert len(prepared) == 1
    # 5 ms before it was due: 15 ms after the first (timer resolution allows a little late, never early)
    assert 0.0145 <= prepared[0] - first.now_s <= 0.019, prepared[0] - first.now_s
    threading.Timer(0.002, trigger.set).start()  # this one comes before the warm-up's time: no warm-up
    assert loop.wait() is not None and len(prepared) == 1
    t0 = _time.monotonic()
    assert loop.wait() is not None and loop.overruns == 1  # none came: the timeout still counts from the start
    assert 0.025 <= _time.monotonic() - t0 <= 0.045 and len(prepared) == 2

def test_events_that_differ_only_in_their_numbers_are_logged_once(caplog):
    """A policy whose every chunk (10 Hz) is refused with another distance logs the first refusal, not ten a second;
    another kind of event still gets its line."""
    from umi_core.logutil import RateLimitedLog, alike

    log = RateLimitedLog(logging.getLogger("t.events"), interval_s=10.0)
    texts = [f"trajectory refused: it starts {d:.3f} m / 0.62 rad from the TCP (start limits 0.1 m / 0.5 rad)"
             for d in (0.223, 0.219, 0.215)] + ["policy selected: a -> b", "policy selected: b -> a"]
    with caplog.at_level(logging.WARNING, logger="t.events"):
        for text in texts:
            log.warning(alike(text), "%s", text)
    assert [r.getMessage() for r in caplog.records] == [texts[0], texts[3], texts[4]]
    assert alike("TRACK -> HOLD: policy server 'a2' is gone") == "TRACK -> HOLD: policy server 'a#' is gone"


def test_a_signal_stops_even_while_the_main_thread_holds_the_lock_that_stopping_takes():
    # The handler runs in the main thread, between two bytecodes: here inside `with lock`, as it may run inside
    # threading.Event.wait() holding the event's lock. Called from the handler, the callback would wait forever.
    lock = threading.Lock()
    got: list[int] = []

    def callback(signum: int) -> None:
        with lock:
            got.append(signum)

    previous = signal.getsignal(signal.SIGUSR1)
    with StopSignals(callback, (signal.SIGUSR1,)):
        with lock:
            os.kill(os.getpid(), signal.SIGUSR1)
            time.sleep(0.2)  # the Python-level handler runs in here
            assert got == []
        assert wait_for(lambda: got, 5.0, what="the callback") == [signal.SIGUSR1]
    assert signal.getsignal(signal.SIGUSR1) is previous
    assert signal.set_wakeup_fd(-1) == -1  # closed: the process's wakeup fd is unset again


def test_gc_watch_counts_collections_and_their_longest_pause_until_closed():
    import gc

    watch = GcWatch()
    garbage = [[] for _ in range(1000)]
    for a, b in zip(garbage, garbage[1:], strict=False):
        a.append(b), b.append(a)  # cycles: only the cyclic collector frees them
    del garbage, a, b
    gc.collect()
    assert watch.collections >= 1 and watch.max_pause_s > 0.0
    watch.close()
    seen = watch.collections
    gc.collect()
    assert watch.collections == seen
