"""Latency injection on the bus: per key-expression delay, jitter and drop probability.

Applied by the typed publisher (like ``tc netem`` on egress), so any link can be slowed or made lossy without
touching service code. Rules come from the compose file (``netem:``), the ``UMI_NETEM`` environment variable or
the CLI's ``--netem`` flag, all in the same form::

    umi/*/joints/command delay=20ms jitter=2ms drop=0.01; umi/*/odom/pose delay=10ms

``sent_ns`` is stamped when the service publishes, before the delay, so subscribers measure the injected delay
as latency. Jitter is Gaussian (std = jitter), truncated at zero delay; samples of one publisher keep their
order (a late one holds back the ones after it), as on a real single link.
"""

from __future__ import annotations

import heapq
import os
import random
import re
import threading
import time
from collections.abc import Callable

import zenoh
from pydantic import BaseModel, ConfigDict, Field, field_validator

ENV_VAR = "UMI_NETEM"


class NetemRule(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    key: str = Field(description="key expression the rule applies to, e.g. umi/*/joints/command")
    delay_ms: float = Field(0.0, ge=0.0)
    jitter_ms: float = Field(0.0, ge=0.0)
    drop: float = Field(0.0, ge=0.0, le=1.0, description="probability that a sample is never sent")

    @field_validator("key")
    @classmethod
    def _valid_key(cls, key: str) -> str:
        try:
            zenoh.KeyExpr.autocanonize(key)
        except Exception:
            raise ValueError(f"{key!r} is not a valid Zenoh key expression") from None
        return key

    def spec(self) -> str:
        return f"{self.key} delay={self.delay_ms:g}ms jitter={self.jitter_ms:g}ms drop={self.drop:g}"


_DURATION = re.compile(r"^([0-9]*\.?[0-9]+)\s*(ms|s|us)?$")


def _parse_ms(text: str, what: str) -> float:
    m = _DURATION.match(text.strip())
    if not m:
        raise ValueError(f"netem {what}={text!r} is not a duration: write e.g. {what}=20ms")
    value, unit = float(m.group(1)), m.group(2) or "ms"
    return value * {"ms": 1.0, "s": 1000.0, "us": 1e-3}[unit]


def parse_rules(spec: str) -> list[NetemRule]:
    """Parse ``KEY delay=20ms jitter=2ms drop=0.01; KEY2 ...`` (the env var / CLI form)."""
    rules = []
    for part in (p.strip() for p in spec.split(";")):
        if not part:
            continue
        key, *options = part.split()
        values: dict[str, float] = {}
        for opt in options:
            name, sep, value = opt.partition("=")
            if not sep or name not in ("delay", "jitter", "drop"):
                raise ValueError(
                    f"netem option {opt!r} in {part!r} is not understood: use delay=20ms, jitter=2ms or drop=0.01"
                )
            if name == "drop":
                values["drop"] = float(value.rstrip("%")) / (100.0 if value.endswith("%") else 1.0)
            else:
                values[f"{name}_ms"] = _parse_ms(value, name)
        rules.append(NetemRule(key=key, **values))
    return rules


def format_rules(rules: list[NetemRule]) -> str:
    return "; ".join(r.spec() for r in rules)


class DelayLine:
    """One background thread per process that sends delayed samples when they are due."""

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, Callable[[], None]]] = []
        self._cv = threading.Condition()
        self._counter = 0
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="umi-netem", daemon=True)
        self._thread.start()

    def submit(self, due_mono_s: float, send: Callable[[], None]) -> None:
        with self._cv:
            self._counter += 1
            heapq.heappush(self._heap, (due_mono_s, self._counter, send))
            self._cv.notify()

    def _run(self) -> None:
        with self._cv:
            while not self._closed:
                if not self._heap:
                    self._cv.wait()
                    continue
                wait = self._heap[0][0] - time.monotonic()
                if wait > 0:
                    self._cv.wait(wait)
                    continue
                _, _, send = heapq.heappop(self._heap)
                self._cv.release()
                try:
                    send()
                except Exception:
                    pass  # the session may be closing; a lost delayed sample is what netem would do too
                finally:
                    self._cv.acquire()

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify()


class Netem:
    """The rules of one process and the delay line that applies them."""

    def __init__(self, rules: list[NetemRule], seed: int | None = None):
        self.rules = list(rules)
        self._rng = random.Random(seed)
        self._line: DelayLine | None = None
        self._lock = threading.Lock()

    @classmethod
    def from_env(cls, extra: list[NetemRule] | None = None) -> Netem:
        rules = list(extra or [])
        spec = os.environ.get(ENV_VAR, "")
        if spec:
            rules += parse_rules(spec)
        seed = os.environ.get("UMI_NETEM_SEED")
        return cls(rules, seed=int(seed) if seed else None)

    def rule_for(self, key: str) -> NetemRule | None:
        """The last rule whose key expression intersects ``key`` (later rules override earlier ones)."""
        match = None
        for rule in self.rules:
            if zenoh.KeyExpr(rule.key).intersects(zenoh.KeyExpr(key)):
                match = rule
        return match

    def link(self, rule: NetemRule) -> NetemLink:
        with self._lock:
            if self._line is None:
                self._line = DelayLine()
        return NetemLink(rule, self._line, self._rng)

    def close(self) -> None:
        if self._line is not None:
            self._line.close()


class NetemLink:
    """Applies one rule to one publisher."""

    def __init__(self, rule: NetemRule, line: DelayLine, rng: random.Random):
        self.rule = rule
        self._line = line
        self._rng = rng
        self._last_due = 0.0
        self.dropped = 0

    def send(self, send_now: Callable[[], None]) -> bool:
        """Send through the link; False if the rule dropped the sample."""
        if self.rule.drop > 0.0 and self._rng.random() < self.rule.drop:
            self.dropped += 1
            return False
        delay_ms = self.rule.delay_ms
        if self.rule.jitter_ms > 0.0:
            delay_ms = max(0.0, self._rng.gauss(delay_ms, self.rule.jitter_ms))
        if delay_ms <= 0.0 and self._last_due <= time.monotonic():
            send_now()
            return True
        due = max(time.monotonic() + delay_ms / 1e3, self._last_due)
        self._last_due = due
        self._line.submit(due, send_now)
        return True
