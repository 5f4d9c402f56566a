"""The typed layer over Zenoh: publishers and subscribers built only from the stream registry.

- A publisher sets the Zenoh encoding to ``application/protobuf;<schema>``, fills the header (sent_ns, seq,
  source, host), refuses a message of the wrong type (TypeError: a programming error) and refuses, counts and
  logs one with a non-finite float (returns False).
- A subscriber drops samples of the wrong schema, undecodable payloads and non-finite messages: counted per
  reason, logged at most once per second, never raised into the caller. It keeps per-stream statistics (rate,
  clock-corrected latency, losses) and the latest good message.
- Latency injection (netem) is applied on the publishing side.
"""

from __future__ import annotations

import atexit
import logging
import os
import sys
import threading
from collections.abc import Callable
from time import time_ns
from typing import Any, Generic, TypeVar

import zenoh
from google.protobuf.message import DecodeError, Message

from umi_core import streams as registry
from umi_core.checks import COMPILED, read_header, wire_check_parts, wire_finite_check
from umi_core.clock import SKEW_NS, ClockSync, default_host_id
from umi_core.logutil import RateLimitedLog
from umi_core.netem import Netem, NetemLink
from umi_core.stats import StreamStatsTracker

log = logging.getLogger(__name__)
_rl = RateLimitedLog(log)

M = TypeVar("M", bound=Message)

_PRIORITY = {p: getattr(zenoh.Priority, p.value) for p in registry.Priority}
_CONGESTION = {"drop": zenoh.CongestionControl.DROP, "block": zenoh.CongestionControl.BLOCK}

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"

# Drop reasons, as counted and reported.
WRONG_SCHEMA = "wrong_schema"
UNDECODABLE = "undecodable"
NON_FINITE = "non_finite"
CALLBACK_ERROR = "callback_error"


def zenoh_config(
    mode: str = "peer",
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    multicast_scouting: bool = False,
    extra: dict[str, Any] | None = None,
) -> zenoh.Config:
    """A Zenoh config from the few settings our compose files carry (extra: raw json5 paths -> values)."""
    import json

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(multicast_scouting))
    if connect is not None:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if listen is not None:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    for path, value in (extra or {}).items():
        conf.insert_json5(path, json.dumps(value))
    return conf


def _finiteness(msg_type: type[Message]) -> tuple[bool, Any, Any, bool]:
    """``(has_header, scan, walk, doubles_only)`` of a stream's type: the finiteness check that publisher and
    subscriber inline on the hot path, ``not scan(payload, doubles_only) or walk(msg)`` (walk None: no floats)."""
    has_header = "header" in msg_type.DESCRIPTOR.fields_by_name
    return has_header, *(wire_check_parts(msg_type.DESCRIPTOR, skip_header=has_header) or (None, None, False))


class Publisher(Generic[M]):
    def __init__(self, bus: Bus, stream: registry.Stream, key: str):
        self.stream = stream
        self.key = key
        self._bus = bus
        self._msg_type = stream.msg_type
        self._has_header, self._scan, self._walk, self._doubles_only = _finiteness(stream.msg_type)
        self._encoding = zenoh.Encoding(stream.encoding)
        qos = stream.qos
        self._zpub = bus.session.declare_publisher(
            key,
            encoding=self._encoding,
            congestion_control=_CONGESTION[qos.congestion],
            priority=_PRIORITY[qos.priority],
            express=qos.express,
            reliability=zenoh.Reliability.RELIABLE if qos.reliable else zenoh.Reliability.BEST_EFFORT,
        )
        self._source = bus.source
        self._host = bus.host
        rule = bus.netem.rule_for(key)
        self._netem: NetemLink | None = bus.netem.link(rule) if rule else None
        self.seq = 0
        self.sent = 0
        self.rejected = 0

    def publish(self, msg: M, stamp_ns: int | None = None) -> bool:
        """Fill the header and send. Returns False (counted, logged) if the message is not finite."""
        if type(msg) is not self._msg_type:
            raise TypeError(
                f"stream {self.stream.name!r} carries {self.stream.schema}, not {type(msg).__name__}"
            )
        if self._has_header:
            header = msg.header
            self.seq = seq = self.seq + 1
            sent_ns = time_ns() + SKEW_NS  # = clock.now_ns(), inlined on the hot path
            header.seq = seq
            header.sent_ns = sent_ns
            header.source = self._source
            header.host = self._host
            if stamp_ns is not None:
                header.stamp_ns = stamp_ns
            elif not header.stamp_ns:
                header.stamp_ns = sent_ns
        payload = msg.SerializeToString()
        walk = self._walk
        if walk is not None and self._scan(payload, self._doubles_only) and not walk(msg):
            self.rejected += 1
            _rl.warning(f"reject:{self.key}", "refused to publish a non-finite %s on %s", self.stream.schema, self.key)
            return False
        if self._netem is None:
            self._zpub.put(payload)
        else:
            self._netem.send(lambda: self._zpub.put(payload))
        self.sent += 1
        return True

    def close(self) -> None:
        self._zpub.undeclare()


class Subscriber(Generic[M]):
    def __init__(
        self,
        bus: Bus,
        stream: registry.Stream,
        key: str,
        callback: Callable[[M], None] | None,
    ):
        self.stream = stream
        self.key = key
        self.stats = StreamStatsTracker(key)
        self._bus = bus
        self._msg_type = stream.msg_type
        self._encoding = zenoh.Encoding(stream.encoding)
        self._has_header, self._scan, self._walk, self._doubles_only = _finiteness(stream.msg_type)
        self._callback = callback
        self._latest: M | None = None
        self._cv = threading.Condition()
        self._waiters = 0  # notify only when someone waits: the hot path skips the condition otherwise
        self._clock = bus.clock
        self._own_host = bus.host
        self._zsub = bus.session.declare_subscriber(key, self._on_sample)

    @property
    def latest(self) -> M | None:
        """The last good message (or None); reading it never blocks on the network."""
        return self._latest

    def wait(self, timeout_s: float, after_received: int | None = None) -> M | None:
        """Block until a good message arrives (beyond ``after_received`` good ones, default: any new one)."""
        target = (self.stats.received if after_received is None else after_received) + 1
        with self._cv:
            self._waiters += 1
            try:
                self._cv.wait_for(lambda: self.stats.received >= target, timeout_s)
            finally:
                self._waiters -= 1
        return self._latest if self.stats.received >= target else None

    def _drop(self, reason: str, detail: str) -> None:
        self.stats.on_drop(reason)
        _rl.warning(f"{reason}:{self.key}", "dropped a sample on %s: %s", self.key, detail)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        receive_ns = time_ns() + SKEW_NS  # = clock.now_ns(), inlined on the hot path
        try:
            if sample.encoding != self._encoding:
                self._drop(WRONG_SCHEMA, f"encoding {str(sample.encoding)!r}, expected {self.stream.encoding!r}")
                return
            payload = sample.payload.to_bytes()
            msg = self._msg_type()
            try:
                msg.ParseFromString(payload)
            except DecodeError as exc:
                self._drop(UNDECODABLE, f"not a valid {self.stream.schema} ({exc})")
                return
            walk = self._walk
            if walk is not None and self._scan(payload, self._doubles_only) and not walk(msg):
                self._drop(NON_FINITE, f"a {self.stream.schema} with a NaN or infinite value")
                return
            if self._has_header:
                # From the payload's bytes where compiled: cheaper than four reads of the decoded header (in
                # Python, dearer: the header would be decoded twice).
                fields = read_header(payload) if COMPILED else None
                if fields is None:  # not compiled, or a header not leading the payload (another encoder's order)
                    h = msg.header
                    fields = h.sent_ns, h.seq, h.source, h.host
                sent_ns, seq, source, host = fields
                offset_ns = 0 if host == self._own_host else self._clock.offset_ns(host)
                self.stats.on_message(sent_ns, seq, (host, source), receive_ns, offset_ns)
            else:
                self.stats.received += 1
            self._latest = msg
            if self._waiters:
                with self._cv:
                    self._cv.notify_all()
            if self._callback is not None:
                try:
                    self._callback(msg)
                except Exception:
                    self.stats.on_drop(CALLBACK_ERROR)
                    log.exception("callback for %s raised; the subscription goes on", self.key)
        except Exception:  # never let anything escape into Zenoh's thread
            self.stats.on_drop(CALLBACK_ERROR)
            log.exception("unexpected error handling a sample on %s", self.key)

    def close(self) -> None:
        self._zsub.undeclare()


class Server:
    """A typed queryable: decodes each request, calls ``handler(request) -> reply`` and answers it; a request that
    does not decode, or a handler that raises, gets an error reply of one sentence and is counted."""

    def __init__(self, bus: Bus, endpoint: registry.Queryable, key: str, handler: Callable[[Any], Message]):
        self.endpoint = endpoint
        self.key = key
        self._handler = handler
        self._reply_encoding = endpoint.reply_encoding
        self._finite = wire_finite_check(endpoint.request_type.DESCRIPTOR)
        self.answered = 0
        self.refused = 0
        self._zq = bus.session.declare_queryable(key, self._on_query)

    def _refuse(self, query: zenoh.Query, why: str) -> None:
        self.refused += 1
        _rl.warning(f"refused:{self.key}", "refused a query on %s: %s", self.key, why)
        query.reply_err(why)

    def _on_query(self, query: zenoh.Query) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            request = self.endpoint.request_type()
            try:
                request.ParseFromString(payload)
            except DecodeError:
                self._refuse(query, f"the request is not a valid {self.endpoint.request_type.__name__}")
                return
            if self._finite is not None and not self._finite(request, payload):
                self._refuse(query, "the request holds a NaN or infinite value")
                return
            try:
                reply = self._handler(request)
            except Exception as exc:
                log.exception("handler of %s raised", self.key)
                self._refuse(query, f"{type(exc).__name__}: {exc}")
                return
            query.reply(self.key, reply.SerializeToString(), encoding=self._reply_encoding)
            self.answered += 1
        except Exception:  # never let anything escape into Zenoh's thread
            log.exception("unexpected error answering a query on %s", self.key)

    def close(self) -> None:
        self._zq.undeclare()


class QueryError(RuntimeError):
    """A typed query got an error reply or no reply."""


class Bus:
    """One Zenoh session of one process, with its typed publishers/subscribers, clock sync and netem rules."""

    def __init__(
        self,
        config: zenoh.Config | None = None,
        *,
        robot: str = "go2",
        source: str | None = None,
        host: str | None = None,
        netem: Netem | None = None,
    ):
        self.robot = robot
        self.source = source or os.path.basename(sys.argv[0]) or "umi"
        self.host = host or default_host_id()
        self.netem = netem if netem is not None else Netem.from_env()
        self.session = zenoh.open(config if config is not None else zenoh_config(connect=[DEFAULT_ENDPOINT]))
        self.clock = ClockSync(self.session, self.host)
        self.publishers: list[Publisher] = []
        self.subscribers: list[Subscriber] = []
        self.servers: list[Server] = []
        self._closed = False
        # A Zenoh session still open at interpreter exit can hang the exit: close it on the way out.
        atexit.register(self.close)

    def _key(self, stream: registry.Stream, params: dict[str, str]) -> str:
        params = {"robot": self.robot, **params}
        if all(p in params for p in stream.params):
            return stream.key(**params)
        return stream.wildcard_key(**params)

    def publisher(self, stream_name: str, **params: str) -> Publisher:
        """Typed publisher for a registry stream (``name=`` for per-service / per-policy streams)."""
        stream = registry.stream(stream_name)
        pub = Publisher(self, stream, stream.key(**{"robot": self.robot, **params}))
        self.publishers.append(pub)
        return pub

    def subscriber(self, stream_name: str, callback: Callable[[Any], None] | None = None, **params: str) -> Subscriber:
        """Typed subscriber; parameters left out (or given as "*") match any value."""
        stream = registry.stream(stream_name)
        sub = Subscriber(self, stream, self._key(stream, params), callback)
        self.subscribers.append(sub)
        return sub

    def serve(self, name: str, handler: Callable[[Any], Message], **params: str) -> Server:
        """Answer a registry queryable (``umi_core.streams.QUERYABLES``) with ``handler(request) -> reply``."""
        endpoint = registry.queryable(name)
        server = Server(self, endpoint, endpoint.key(**{"robot": self.robot, **params}), handler)
        self.servers.append(server)
        return server

    def call(self, name: str, request: Message, timeout_s: float = 5.0, **params: str) -> Message:
        """Query a registry queryable and return its typed reply; QueryError on an error reply or none."""
        endpoint = registry.queryable(name)
        if type(request) is not endpoint.request_type:
            raise TypeError(f"queryable {name!r} takes {endpoint.request_type.__name__}, not {type(request).__name__}")
        key = endpoint.key(**{"robot": self.robot, **params})
        replies = self.session.get(key, payload=request.SerializeToString(), timeout=timeout_s,
                                   encoding=endpoint.request_encoding)
        for reply in replies:
            if reply.ok is None:
                raise QueryError(f"{key}: {reply.err.payload.to_bytes().decode(errors='replace')}")
            msg = endpoint.reply_type()
            try:
                msg.ParseFromString(reply.ok.payload.to_bytes())
            except DecodeError:
                raise QueryError(f"{key}: the reply is not a valid {endpoint.reply_encoding}") from None
            return msg
        raise QueryError(f"no reply from {key} within {timeout_s:g} s: is the service running?")

    @property
    def dropped(self) -> int:
        # The counters directly: a full snapshot (percentiles) per subscriber is not needed for a total.
        return sum(sum(s.stats.dropped.values()) for s in self.subscribers)

    @property
    def rejected(self) -> int:
        return sum(p.rejected for p in self.publishers)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        atexit.unregister(self.close)
        for entity in [*self.servers, *self.subscribers, *self.publishers]:
            try:
                entity.close()
            except Exception:
                pass
        self.clock.close()
        self.netem.close()
        self.session.close()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
