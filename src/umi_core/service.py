"""The one base of every service: config, Zenoh session, liveliness, 1 Hz status, a precise rate loop, clean stop.

A service is a class with a pydantic ``Config`` and three hooks::

    class Wbc(Service):
        class Config(ServiceConfig):
            rate_hz: float = 50.0

        def setup(self):            # declare publishers/subscribers, load models
            self.cmd = self.bus.publisher("joints/command")

        def step(self, tick):       # called at Config.rate_hz on the monotonic clock (omit for event-driven)
            ...

It is started by the launcher (``umi up``) or by hand with ``python -m umi_core.run COMPOSE SERVICE``.
"""

from __future__ import annotations

import collections
import ctypes
import gc
import logging
import os
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict

from umi_core import msgs
from umi_core.bus import Bus
from umi_core.logutil import RateLimitedLog, alike
from umi_core.signals import StopSignals
from umi_core.streams import SERVICE_TOKEN

State = msgs.ServiceStatus.State


class ServiceConfig(BaseModel):
    """Base of service configs: unknown parameters are an error, not silently ignored."""

    model_config = ConfigDict(extra="forbid")

    # Main loop rate; None = the service is driven by its subscriptions only.
    rate_hz: float | None = None


@dataclass
class Tick:
    index: int
    deadline_s: float  # monotonic time this tick was due
    now_s: float  # monotonic time it actually started
    lateness_s: float


def _reduce_timer_slack() -> None:
    # Linux coalesces timers by up to 50 us by default; a control loop wants its wake-ups on time.
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(29, 10_000, 0, 0, 0)  # PR_SET_TIMERSLACK = 29, value in ns
    except (OSError, AttributeError):
        pass


class RateLoop:
    """Absolute deadlines on the monotonic clock (no drift); a tick more than a period late is an overrun and
    the missed ticks are skipped rather than bunched up."""

    def __init__(self, rate_hz: float, window: int = 1024):
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        _reduce_timer_slack()
        self.period_s = 1.0 / rate_hz
        self.rate_hz = rate_hz
        self._start = time.monotonic()
        self._next_index = 0
        self.overruns = 0
        self._lateness = np.zeros(window)
        self._ticks = np.zeros(window)
        self._n = 0

    def wait(self, stop: threading.Event | None = None) -> Tick | None:
        """Sleep until the next deadline; returns None if ``stop`` was set meanwhile."""
        deadline = self._start + self._next_index * self.period_s
        now = time.monotonic()
        if now - deadline > self.period_s:
            missed = int((now - deadline) / self.period_s)
            self.overruns += 1
            self._next_index += missed
            deadline = self._start + self._next_index * self.period_s
        remaining = deadline - time.monotonic()
        if remaining > 0 and stop is not None and stop.wait(remaining):
            return None
        # Event.wait may return a hair early (its timeout is rounded); never start a tick before its deadline.
        while (remaining := deadline - time.monotonic()) > 0:
            time.sleep(remaining)
        now = time.monotonic()
        i = self._n % len(self._lateness)
        self._lateness[i] = now - deadline
        self._ticks[i] = now
        self._n += 1
        tick = Tick(self._next_index, deadline, now, now - deadline)
        self._next_index += 1
        return tick

    def stats(self) -> tuple[float, float, float]:
        """(measured rate Hz over the last second, lateness p50 ms, lateness p99 ms)."""
        n = min(self._n, len(self._lateness))
        if n == 0:
            return 0.0, 0.0, 0.0
        now = time.monotonic()
        ticks = self._ticks[:n]
        rate = float(np.count_nonzero(ticks > now - 1.0))
        lateness_ms = self._lateness[:n] * 1e3
        return rate, float(np.percentile(lateness_ms, 50)), float(np.percentile(lateness_ms, 99))


class TriggerLoop:
    """Steps when an input arrives (``Service.trigger`` set by a subscription callback) instead of on a clock, with
    rate_hz as the expected rate: with no trigger for 1.5 periods it steps anyway (an overrun), so the service
    still notices stale inputs. Same interface as RateLoop; its jitter is |period - 1 / rate_hz|."""

    def __init__(self, rate_hz: float, trigger: threading.Event, window: int = 1024,
                 prepare: Callable[[], None] | None = None, prepare_lead_s: float = 0.0):
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        self.rate_hz = rate_hz
        self.period_s = 1.0 / rate_hz
        self.trigger = trigger
        # prepare() runs prepare_lead_s before the trigger is next expected (one period after the last), unless
        # it came already: a service warms the code and data its step will touch (Service.prepare_step).
        self._prepare = prepare if prepare_lead_s > 0 else None
        self._prepare_lead_s = prepare_lead_s
        self.overruns = 0
        self._index = 0
        self._last: float | None = None
        self._jitter = np.zeros(window)
        self._ticks = np.zeros(window)
        self._n = 0

    def wait(self, stop: threading.Event | None = None) -> Tick | None:
        timeout_s = 1.5 * self.period_s
        if self._prepare is not None and self._last is not None:
            start = time.monotonic()
            until_s = self._last + self.period_s - self._prepare_lead_s - start
            if until_s > 0 and not self.trigger.wait(until_s):
                self._prepare()
            timeout_s = max(0.0, start + timeout_s - time.monotonic())
        fired = self.trigger.wait(timeout_s)
        self.trigger.clear()
        if stop is not None and stop.is_set():
            return None
        now = time.monotonic()
        if not fired:
            self.overruns += 1
        i = self._n % len(self._ticks)
        self._ticks[i] = now
        self._jitter[i] = abs(now - self._last - self.period_s) if self._last is not None else 0.0
        self._last = now
        self._n += 1
        tick = Tick(self._index, now, now, 0.0)
        self._index += 1
        return tick

    def stats(self) -> tuple[float, float, float]:
        """(measured rate Hz over the last second, period jitter p50 ms, p99 ms)."""
        n = min(self._n, len(self._ticks))
        if n == 0:
            return 0.0, 0.0, 0.0
        rate = float(np.count_nonzero(self._ticks[:n] > time.monotonic() - 1.0))
        jitter_ms = self._jitter[:n] * 1e3
        return rate, float(np.percentile(jitter_ms, 50)), float(np.percentile(jitter_ms, 99))


class Service:
    """Subclass this; see the module doc."""

    Config: ClassVar[type[ServiceConfig]] = ServiceConfig

    def __init__(self, name: str, cfg: ServiceConfig, bus: Bus):
        self.name = name
        self.cfg = cfg
        self.bus = bus
        self.log = logging.getLogger(name)
        self.stop_event = threading.Event()
        self.state = State.STATE_STARTING
        self.last_event = ""
        # Events not yet in a published status: each gets its own status (a burst is not coalesced into its last).
        self.unreported_events: collections.deque[str] = collections.deque(maxlen=64)
        self.status_wake = threading.Event()  # set by event(): publish the status now, not at the next second
        self._events = RateLimitedLog(self.log, interval_s=10.0)
        self.loop: RateLoop | TriggerLoop | None = None
        # Set in setup() (and .set() from a subscription callback) to step on an input's arrival, not a clock.
        self.trigger: threading.Event | None = None
        self.prepare_lead_s = 0.0  # > 0 (set in setup(), with a trigger): prepare_step() runs that long before it
        self.setup_done = False  # set when setup() has returned; the status reporter asks for metrics() only then
        self.gc_watch: GcWatch | None = None  # from setup()'s end: the collections in the running service

    # --- hooks -------------------------------------------------------------------------------------------------
    def setup(self) -> None:
        """Declare publishers and subscribers, load what the service needs."""

    def step(self, tick: Tick) -> None:
        """One iteration of the main loop (only called when Config.rate_hz is set)."""

    def prepare_step(self) -> None:
        """With a trigger: called ``prepare_lead_s`` before the next trigger is expected, when that is > 0. Run
        the step's heaviest code here on the last inputs, without effects: right after a wait it runs several
        times slower than hot (its caches taken by other processes), and this moves that cost off the step."""

    def teardown(self) -> None:
        """Release what setup() took. Publishers/subscribers and the session are closed by the runtime."""

    def metrics(self) -> dict[str, float]:
        """Service-specific numbers for the status message."""
        return {}

    # --- helpers -----------------------------------------------------------------------------------------------
    def event(self, text: str) -> None:
        """Record a noteworthy event: shown in the status (every one), logged at most once per 10 s among the
        events that differ only in their numbers (say, each chunk of a policy refused for starting too far)."""
        self.last_event = text
        self.unreported_events.append(text)
        self._events.warning(alike(text), "%s", text)
        self.status_wake.set()  # the status reporter publishes it now, on its own thread

    def stop(self) -> None:
        self.stop_event.set()

    # --- runtime -----------------------------------------------------------------------------------------------
    def run(self) -> None:
        """setup, loop until stopped, teardown (the runtime in umi_core.run calls this)."""
        try:
            self.setup()  # inside the try: a setup() that fails half-way still gets its teardown()
            self.setup_done = True
            self.gc_watch = GcWatch()
            self.state = State.STATE_RUNNING
            if self.cfg.rate_hz:
                self.loop = (RateLoop(self.cfg.rate_hz) if self.trigger is None
                             else TriggerLoop(self.cfg.rate_hz, self.trigger, prepare=self.prepare_step,
                                              prepare_lead_s=self.prepare_lead_s))
                while not self.stop_event.is_set():
                    tick = self.loop.wait(self.stop_event)
                    if tick is None:
                        break
                    self.step(tick)
            else:
                self.stop_event.wait()
        finally:
            self.state = State.STATE_STOPPING
            self.teardown()
            if self.gc_watch is not None:
                self.gc_watch.close()


class GcWatch:
    """Python's cyclic garbage collector from now on: collections, and the longest pause. A collection stops every
    Python thread of the process, a control loop's too; the status carries both (`gc_collections`,
    `gc_pause_max_ms` in its metrics), so a latency tail can be told apart from one."""

    def __init__(self) -> None:
        self.collections = 0
        self.max_pause_s = 0.0
        self._start = 0.0
        gc.callbacks.append(self._on_gc)

    def _on_gc(self, phase: str, _info: dict) -> None:
        if phase == "start":
            self._start = time.perf_counter()
        else:
            self.collections += 1
            self.max_pause_s = max(self.max_pause_s, time.perf_counter() - self._start)

    def close(self) -> None:
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)


EVENT_STATUS_MIN_PERIOD_S = 0.05


class StatusReporter:
    """Liveliness token + ServiceStatus at 1 Hz on umi/<robot>/svc/<name>/status, also answered on query."""

    def __init__(self, service: Service, period_s: float = 1.0):
        self._svc = service
        self._bus = service.bus
        self._period_s = period_s
        self._started = time.monotonic()
        self._token = self._bus.session.liveliness().declare_token(
            SERVICE_TOKEN.format(robot=self._bus.robot, name=service.name)
        )
        self._pub = self._bus.publisher("svc/status", name=service.name)
        self._latest: bytes = b""
        self._queryable = self._bus.session.declare_queryable(self._pub.key, self._on_query)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="umi-status", daemon=True)

    def start(self) -> None:
        self._publish()
        self._thread.start()

    def build(self) -> msgs.ServiceStatus:
        svc = self._svc
        status = msgs.ServiceStatus(
            name=svc.name, host=self._bus.host, pid=os.getpid(), state=svc.state,
            uptime_s=time.monotonic() - self._started, last_event=svc.last_event,
        )
        if svc.loop is not None:
            rate, p50, p99 = svc.loop.stats()
            status.target_rate_hz = svc.loop.rate_hz
            status.loop_rate_hz = rate
            status.period_jitter_p50_ms = p50
            status.period_jitter_p99_ms = p99
            status.overruns = svc.loop.overruns
        status.dropped = self._bus.dropped
        status.rejected = self._bus.rejected
        status.inputs.extend(s.stats.snapshot().to_proto() for s in self._bus.subscribers)
        try:
            # metrics() reads what setup() makes: asked only once setup() has completed.
            for k, v in (svc.metrics() if svc.setup_done else {}).items():
                status.metrics[k] = float(v)
            if svc.gc_watch is not None:
                status.metrics["gc_collections"] = float(svc.gc_watch.collections)
                status.metrics["gc_pause_max_ms"] = svc.gc_watch.max_pause_s * 1e3
        except Exception as exc:  # a broken metrics() must not take the status down
            svc.event(f"metrics() failed: {exc}")
        return status

    def _publish(self) -> None:
        """One status; or one per event that happened since the last one, each naming its event."""
        pending = self._svc.unreported_events
        events = []
        while pending:
            events.append(pending.popleft())
        status = self.build()
        for text in events[:-1]:
            status.last_event = text
            self._pub.publish(status)
        if events:
            status.last_event = events[-1]
        if self._pub.publish(status):
            self._latest = status.SerializeToString()

    def _on_query(self, query) -> None:
        if self._latest:
            query.reply(self._pub.key, self._latest, encoding=self._pub.stream.encoding)

    def _run(self) -> None:
        wake = self._svc.status_wake
        while not self._stop.is_set():
            wake.wait(self._period_s)
            wake.clear()
            if self._stop.is_set():
                break
            try:
                self._publish()
            except Exception as exc:  # the session may be closing
                self._svc.log.debug("status publish failed: %s", exc)
            self._stop.wait(EVENT_STATUS_MIN_PERIOD_S)  # a burst of events: one status each, in one go

    def close(self) -> None:
        self._stop.set()
        self._svc.status_wake.set()
        try:
            self._publish()  # last word: STOPPING
        except Exception:
            pass
        for entity in (self._queryable, self._token):
            try:
                entity.undeclare()
            except Exception:
                pass


def install_signal_handlers(service: Service) -> StopSignals:
    """SIGINT/SIGTERM stop the service (from a thread of their own: see umi_core.signals)."""
    def _stop(signum: int) -> None:
        service.log.info("received %s, stopping", signal.Signals(signum).name)
        service.stop()

    return StopSignals(_stop)
