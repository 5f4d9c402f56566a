"""``umi record`` and ``umi replay``: the bus to an MCAP file and back."""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated

import typer
from mcap.exceptions import McapError
from mcap.writer import MCAP0_MAGIC
from rich.live import Live
from rich.table import Table
from rich.text import Text

from umi_core import record as rec
from umi_core import streams
from umi_core.cli import app
from umi_core.cli.common import ComposeOpt, ConnectOpt, console, err_console, fail, open_bus
from umi_core.signals import StopSignals

KeysOpt = Annotated[
    list[str] | None,
    typer.Option("--keys", "-k", help="stream name (joints/state) or key expression (umi/...); repeat or "
                                      "separate with commas (default: every stream)"),
]


def _split_keys(keys: list[str] | None) -> list[str] | None:
    if keys is None:
        return None
    out = [k.strip() for item in keys for k in item.split(",") if k.strip()]
    return out or None


def _check_keys(keys: list[str] | None) -> None:
    """Refuse a bad name before joining the bus, so a typo is one sentence and not a connection attempt."""
    if keys is None:
        return
    try:
        rec.resolve_keys(keys, robot="*")
    except streams.UnknownStreamError as exc:
        fail(str(exc))
    except ValueError as exc:
        fail(str(exc))


@contextmanager
def _stop_on_signals() -> Iterator[threading.Event]:
    """Ctrl-C and SIGTERM set an event instead of raising in the middle of writing; a second Ctrl-C aborts."""
    stop = threading.Event()

    def second_interrupt(signum: int) -> None:  # in the handler: is_set() reads a flag, it takes no lock
        if stop.is_set() and signum == signal.SIGINT:
            raise KeyboardInterrupt

    # stop.set() runs on a thread of its own, not in the handler: see umi_core.signals.
    with StopSignals(lambda _signum: stop.set(), in_handler=second_interrupt):
        yield stop


def _live(render: Callable[[], Text]):
    """A live status line on a terminal; nothing (the summary comes at the end) when output is redirected."""
    if console.is_terminal:
        return Live(get_renderable=render, console=console, refresh_per_second=4, transient=True)
    return _NoLive()


class _NoLive:
    def __enter__(self) -> _NoLive:
        return self

    def __exit__(self, *exc: object) -> None:
        pass


def _size(n_bytes: float) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if n_bytes < 1000 or unit == "GB":
            return f"{n_bytes:.0f} {unit}" if unit == "B" else f"{n_bytes:.1f} {unit}"
        n_bytes /= 1000
    return f"{n_bytes:.1f} GB"


def _dropped_text(dropped: dict[str, int]) -> str:
    return ", ".join(f"{n} {reason}" for reason, n in sorted(dropped.items())) or "none"


@app.command()
def record(
    output: Annotated[
        str, typer.Option("--output", "-o", help="MCAP file to write; {time} becomes YYYYmmdd-HHMMSS")
    ] = "umi-{time}.mcap",
    keys: KeysOpt = None,
    duration_s: Annotated[
        float | None, typer.Option("--duration", "-d", help="stop after this many seconds")
    ] = None,
    flush_interval_s: Annotated[
        float, typer.Option("--flush-interval", help="seconds between flushes (a killed recorder loses at most this)")
    ] = rec.DEFAULT_FLUSH_INTERVAL_S,
    chunk_size_bytes: Annotated[int, typer.Option("--chunk-size", help="MCAP chunk size, bytes")] = (
        rec.DEFAULT_CHUNK_SIZE_BYTES
    ),
    compose: ComposeOpt = None,
    connect: ConnectOpt = None,
) -> None:
    """Record streams of the bus to an MCAP file until Ctrl-C (or --duration)."""
    keys = _split_keys(keys)
    _check_keys(keys)
    if duration_s is not None and not duration_s > 0:
        fail(f"--duration must be positive, got {duration_s:g}")
    if not flush_interval_s > 0:
        fail(f"--flush-interval must be positive, got {flush_interval_s:g}")
    if chunk_size_bytes <= 0:
        fail(f"--chunk-size must be positive, got {chunk_size_bytes}")
    bus = open_bus(compose, connect, source="umi-record")
    try:
        recorder = rec.Recorder(bus, output, keys, chunk_size_bytes=chunk_size_bytes,
                                flush_interval_s=flush_interval_s)
        try:
            path = recorder.start()
        except OSError as exc:
            fail(f"cannot write {output}: {exc.strerror or exc}")
        err_console.print(f"recording {', '.join(recorder.keys)} to [bold]{path}[/] (Ctrl-C stops)",
                          highlight=False)
        rate = _RateMeter()

        def render() -> Text:
            st = recorder.stats()
            return Text(
                f"{st.elapsed_s:6.1f} s  {st.messages} messages ({rate.update(st.messages):.0f}/s)  "
                f"{_size(st.bytes)}  {len(st.by_topic)} topics  dropped {_dropped_text(st.dropped)}"
            )

        with _stop_on_signals() as stop, _live(render):
            start_s = time.monotonic()
            while not stop.wait(0.1):
                if duration_s is not None and time.monotonic() - start_s >= duration_s:
                    break
                if recorder.error is not None:
                    break
        st = recorder.stop()
    finally:
        bus.close()
    _print_record_summary(recorder, st)
    if recorder.error is not None:
        fail(recorder.error, code=1)
    if st.messages == 0:
        err_console.print(
            f"nothing was recorded: is anything publishing on {', '.join(recorder.keys)}? (umi topic list)",
            highlight=False,
        )


class _RateMeter:
    """Messages per second over the last refresh interval, for the live line."""

    def __init__(self) -> None:
        self._last = (time.monotonic(), 0)
        self._rate = 0.0

    def update(self, count: int) -> float:
        now = time.monotonic()
        t0, n0 = self._last
        if now - t0 >= 0.5:
            self._rate = (count - n0) / (now - t0)
            self._last = (now, count)
        return self._rate


def _print_record_summary(recorder: rec.Recorder, st: rec.RecorderStats) -> None:
    table = Table("topic", "messages", "rate Hz", title=f"{recorder.path}: {st.elapsed_s:.1f} s")
    elapsed_s = max(st.elapsed_s, 1e-9)
    for topic, n in sorted(st.by_topic.items()):
        table.add_row(topic, str(n), f"{n / elapsed_s:.1f}")
    table.add_section()
    table.add_row("total", str(st.messages), f"{st.messages / elapsed_s:.1f}")
    console.print(table)
    console.print(f"{_size(st.bytes)} of messages; dropped: {_dropped_text(st.dropped)}", highlight=False)


@app.command("replay")
def replay_cmd(
    file: Annotated[Path, typer.Argument(help="MCAP file written by umi record or the recorder service")],
    speed: Annotated[float, typer.Option("--speed", "-s", help="playback speed (2 = twice as fast)")] = 1.0,
    keys: KeysOpt = None,
    restamp: Annotated[
        bool, typer.Option("--restamp", help="move header stamps (and trajectory times) to the present")
    ] = False,
    compose: ComposeOpt = None,
    connect: ConnectOpt = None,
) -> None:
    """Publish a recording back on its keys with its recorded timing (fresh header sent_ns, seq, source)."""
    keys = _split_keys(keys)
    _check_keys(keys)
    if not speed > 0:
        fail(f"--speed must be positive, got {speed:g}")
    if not file.is_file():
        fail(f"{file} does not exist")
    with file.open("rb") as f:
        if f.read(len(MCAP0_MAGIC)) != MCAP0_MAGIC:  # before joining the bus: the file's fault is said first
            fail(f"{file} is not an MCAP file (it does not start with MCAP's magic bytes); umi record and the "
                 "recorder service write them")
    bus = open_bus(compose, connect, source="umi-replay")
    stats = rec.ReplayStats()

    def render() -> Text:
        return Text(
            f"{stats.recording_s:6.1f} s of the recording  {stats.published} published  "
            f"{stats.skipped_total} skipped  late by up to {stats.max_lateness_s * 1e3:.1f} ms"
        )

    try:
        with _stop_on_signals() as stop, _live(render):
            rec.replay(bus, file, speed=speed, keys=keys, restamp=restamp, stop=stop, stats=stats)
    except McapError as exc:
        fail(f"{file} is not a readable MCAP file ({exc})")
    finally:
        bus.close()
    table = Table("topic", "published", title=f"{file}: {stats.recording_s:.1f} s of recording "
                                               f"in {stats.elapsed_s:.1f} s")
    for topic, n in sorted(stats.by_topic.items()):
        table.add_row(topic, str(n))
    console.print(table)
    tail = "; the file ends in a truncated record (its recorder was killed?)" if stats.truncated else ""
    console.print(f"skipped: {_dropped_text(stats.skipped)}; late by up to {stats.max_lateness_s * 1e3:.1f} ms{tail}",
                  highlight=False)
