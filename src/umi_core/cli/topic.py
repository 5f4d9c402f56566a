"""``umi topic list | echo | hz | delay``: look at the streams on the bus (like ``ros2 topic``)."""

from __future__ import annotations

import json
import threading
import time
from typing import Annotated

import typer
from google.protobuf import json_format, text_format
from rich.table import Table

from umi_core import streams
from umi_core.bus import Subscriber
from umi_core.cli import app
from umi_core.cli.common import ComposeOpt, ConnectOpt, JsonOpt, console, fail, open_bus

topic_app = typer.Typer(help="Inspect the streams on the bus.", no_args_is_help=True)
app.add_typer(topic_app, name="topic")

KeyArg = Annotated[str, typer.Argument(help="stream name (joints/state) or key expression (umi/go2/joints/state)")]
RobotOpt = Annotated[str | None, typer.Option("--robot", "-r", help="robot id for stream names (default: any)")]
DurationOpt = Annotated[float | None, typer.Option("--duration", "-d", help="stop after this many seconds")]


def _resolve(key_arg: str, robot: str) -> tuple[str, streams.Stream]:
    try:
        key, stream = streams.resolve_key(key_arg, robot)
    except streams.UnknownStreamError as exc:
        fail(str(exc))
    if stream is None:
        fail(f"{key!r} is not a key of any registry stream (umi topic list --registry shows them)")
    return key, stream


def _open(key_arg: str, robot: str | None, compose, connect):
    """Check the stream name before joining the bus (a typo fails at once), then join."""
    _resolve(key_arg, robot or "*")
    return open_bus(compose, connect, source="umi-topic", robot=robot)


def _typed_subscriber(bus, key_arg: str, robot: str | None, callback=None) -> Subscriber:
    key, stream = _resolve(key_arg, robot or bus.robot)
    sub = Subscriber(bus, stream, key, callback)
    bus.subscribers.append(sub)
    return sub


def _finite_or_none(value: float) -> float | None:
    return value if value == value else None  # NaN (no sample) is not valid JSON


def _run_until(duration_s: float | None, every_s: float, report) -> None:
    start = time.monotonic()
    try:
        while duration_s is None or time.monotonic() - start < duration_s:
            remaining = every_s if duration_s is None else min(every_s, duration_s - (time.monotonic() - start))
            time.sleep(max(0.0, remaining))
            report()
    except KeyboardInterrupt:
        pass


@topic_app.command("list")
def list_(
    duration_s: Annotated[float, typer.Option("--duration", "-d", help="listen this long")] = 1.5,
    registry_only: Annotated[bool, typer.Option("--registry", help="print the stream registry, do not listen")] = False,
    compose: ComposeOpt = None,
    connect: ConnectOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Streams seen on the bus (or, with --registry, all streams the system defines)."""
    if registry_only:
        rows = [
            {"stream": s.name, "key": s.key_template, "type": s.schema, "rate_hz": s.rate_hz,
             "priority": s.qos.priority.value, "congestion": s.qos.congestion, "express": s.qos.express,
             "doc": s.doc}
            for s in streams.STREAMS.values()
        ]
        if as_json:
            print(json.dumps(rows))
            return
        table = Table("stream", "key", "type", "rate Hz", "QoS", "what")
        for r in rows:
            qos = f"{r['priority']} {r['congestion']}{' express' if r['express'] else ''}"
            table.add_row(r["stream"], r["key"], r["type"], f"{r['rate_hz']:g}" if r["rate_hz"] else "-", qos, r["doc"])
        console.print(table)
        return
    bus = open_bus(compose, connect, source="umi-topic")
    seen: dict[str, dict] = {}
    lock = threading.Lock()

    def on_sample(sample) -> None:
        key = str(sample.key_expr)
        with lock:
            entry = seen.setdefault(key, {"count": 0, "encoding": str(sample.encoding), "bytes": 0})
            entry["count"] += 1
            entry["bytes"] += len(sample.payload)

    sub = bus.session.declare_subscriber("umi/**", on_sample)
    time.sleep(duration_s)
    sub.undeclare()
    rows = []
    for key in sorted(seen):
        entry = seen[key]
        stream = streams.stream_for_key(key)
        rows.append({
            "key": key, "stream": stream.name if stream else None,
            "type": streams.schema_of_encoding(entry["encoding"]) or entry["encoding"],
            "rate_hz": entry["count"] / duration_s, "count": entry["count"],
            "mean_bytes": entry["bytes"] / entry["count"],
        })
    bus.close()
    if as_json:
        print(json.dumps(rows))
        return
    table = Table("key", "stream", "type", "rate Hz", "msgs", "bytes/msg")
    for r in rows:
        table.add_row(r["key"], r["stream"] or "[red]not in registry[/]", r["type"], f"{r['rate_hz']:.1f}",
                      str(r["count"]), f"{r['mean_bytes']:.0f}")
    console.print(table if rows else f"nothing published on umi/** in {duration_s:g} s")


@topic_app.command()
def echo(
    key: KeyArg,
    count: Annotated[int | None, typer.Option("--count", "-n", help="stop after this many messages")] = None,
    as_json: JsonOpt = False,
    robot: RobotOpt = None,
    compose: ComposeOpt = None,
    connect: ConnectOpt = None,
) -> None:
    """Print each message of a stream (protobuf text, or one JSON object per line)."""
    bus = _open(key, robot, compose, connect)
    printed = 0
    done = threading.Event()
    lock = threading.Lock()

    def show(msg) -> None:
        nonlocal printed
        with lock:
            if done.is_set():
                return
            if as_json:
                print(json.dumps(json_format.MessageToDict(msg, preserving_proto_field_name=True)), flush=True)
            else:
                print(f"--- {type(msg).DESCRIPTOR.full_name}\n{text_format.MessageToString(msg)}", end="", flush=True)
            printed += 1
            if count is not None and printed >= count:
                done.set()

    _typed_subscriber(bus, key, robot, callback=show)
    try:
        done.wait()
    except KeyboardInterrupt:
        pass
    bus.close()


def _watch(key: str, robot, compose, connect, duration_s, as_json: bool, line, summary) -> None:
    """Subscribe, print ``line(sub, bus)`` every second (unless --json), then ``summary(sub, bus)`` as JSON."""
    bus = _open(key, robot, compose, connect)
    sub = _typed_subscriber(bus, key, robot)

    def report() -> None:
        if not as_json:
            console.print(line(sub, bus), highlight=False)

    _run_until(duration_s, 1.0, report)
    if as_json:
        print(json.dumps(summary(sub, bus)))
    bus.close()


@topic_app.command()
def hz(
    key: KeyArg,
    duration_s: DurationOpt = None,
    as_json: JsonOpt = False,
    robot: RobotOpt = None,
    compose: ComposeOpt = None,
    connect: ConnectOpt = None,
) -> None:
    """Message rate of a stream, printed every second (like ros2 topic hz)."""

    def line(sub, _bus) -> str:
        s = sub.stats.snapshot()
        return f"{sub.key}: {s.rate_hz:8.2f} Hz   received {s.received}   lost {s.lost}   dropped {s.dropped_total}"

    def summary(sub, _bus) -> dict:
        s = sub.stats.snapshot()
        return {"key": sub.key, "rate_hz": s.rate_hz, "received": s.received, "lost": s.lost, "dropped": s.dropped}

    _watch(key, robot, compose, connect, duration_s, as_json, line, summary)


@topic_app.command()
def delay(
    key: KeyArg,
    duration_s: DurationOpt = None,
    as_json: JsonOpt = False,
    robot: RobotOpt = None,
    compose: ComposeOpt = None,
    connect: ConnectOpt = None,
) -> None:
    """Latency of a stream: receive time - header.sent_ns, corrected by the sender host's clock offset."""

    def line(sub, bus) -> str:
        s = sub.stats.snapshot()
        offsets = ", ".join(f"{h} {e.offset_ns / 1e6:+.3f} ms" for h, e in bus.clock.known_offsets().items())
        return (f"{sub.key}: latency mean {s.latency_mean_ms:7.3f} ms  p50 {s.latency_p50_ms:7.3f}  "
                f"p99 {s.latency_p99_ms:7.3f}  n {s.latency_samples}  clock offsets: {offsets or 'same host'}")

    def summary(sub, bus) -> dict:
        s = sub.stats.snapshot()
        return {
            "key": sub.key, "latency_mean_ms": _finite_or_none(s.latency_mean_ms),
            "latency_p50_ms": _finite_or_none(s.latency_p50_ms),
            "latency_p99_ms": _finite_or_none(s.latency_p99_ms),
            "samples": s.latency_samples, "received": s.received,
            "clock_offsets_ms": {h: e.offset_ns / 1e6 for h, e in bus.clock.known_offsets().items()},
        }

    _watch(key, robot, compose, connect, duration_s, as_json, line, summary)
