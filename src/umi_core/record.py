"""Recording the bus to MCAP and replaying it.

- ``Recorder`` subscribes with raw Zenoh subscribers (it records exactly what is on the wire, wrong values
  included) and writes one MCAP channel per concrete key, with the protobuf schema of each message type, so any
  MCAP tool (Foxglove, ``mcap`` CLI) can decode the file without our code. Zenoh callbacks only queue; one
  writer thread does the disk work. Chunks are flushed to the OS every ``flush_interval_s``, so a recorder that
  is killed loses at most its last interval; ``stop()`` writes the summary and index so readers can seek.
- ``read_messages`` reads a file in order, also one whose writer was killed (no summary, truncated tail).
- ``replay`` publishes a file back on its recorded keys through the typed layer (fresh header sent_ns, seq,
  source, host) with the recorded timing.
- ``RecorderService`` runs a Recorder as a service of a compose file.
"""

from __future__ import annotations

import logging
import os
import queue
import struct
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import zenoh
from google.protobuf.message import DecodeError, Message
from mcap.exceptions import EndOfFile, McapError, UnsupportedCompressionError
from mcap.reader import NonSeekingReader
from mcap.stream_reader import CRCValidationError
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer
from mcap_protobuf.decoder import DecoderFactory
from mcap_protobuf.schema import build_file_descriptor_set
from pydantic import Field, field_validator

from umi_core import msgs
from umi_core import streams as registry
from umi_core.bus import Bus, Publisher
from umi_core.clock import now_ns
from umi_core.logutil import RateLimitedLog
from umi_core.service import Service, ServiceConfig, State

log = logging.getLogger(__name__)
_rl = RateLimitedLog(log)

DEFAULT_CHUNK_SIZE_BYTES = 1 << 20
DEFAULT_FLUSH_INTERVAL_S = 1.0
DEFAULT_QUEUE_SIZE = 20_000  # ~100 s of joint states at 200 Hz: rides out a slow disk for a while

# Drop reasons of the recorder, as counted and reported.
QUEUE_FULL = "queue_full"
WRONG_ENCODING = "wrong_encoding"  # not application/protobuf;<schema>
UNKNOWN_SCHEMA = "unknown_schema"  # protobuf, but of a schema not in the registry
UNDECODABLE = "undecodable"
WRITER_FAILED = "writer_failed"  # the writer thread stopped on a disk error

# Skip reasons of replay.
UNKNOWN_TOPIC = "unknown_topic"  # the recorded key is not one of a registry stream
SCHEMA_MISMATCH = "schema_mismatch"  # the recorded schema is not the one the registry has for that key
NON_FINITE = "non_finite"  # refused by the typed publisher

_STOP = object()


def resolve_keys(names_or_keys: Iterable[str], robot: str) -> list[str]:
    """Stream names (``joints/state``) and key expressions (``umi/...``) -> key expressions to subscribe to.

    A name becomes its stream's key for ``robot`` with every other parameter a wildcard. Raises
    UnknownStreamError for a name not in the registry, ValueError for an invalid key expression.
    """
    keys: list[str] = []
    for item in names_or_keys:
        if item.startswith("umi/"):
            try:
                zenoh.KeyExpr(item)
            except zenoh.ZError:
                raise ValueError(
                    f"{item!r} is not a valid Zenoh key expression (no empty chunks, no trailing '/')"
                ) from None
            key = item
        else:
            key = registry.stream(item).wildcard_key(robot=robot)
        if key not in keys:
            keys.append(key)
    return keys


def default_streams() -> list[str]:
    return list(registry.STREAMS)


def expand_output_path(output: str | os.PathLike[str]) -> Path:
    """``{time}`` -> local time YYYYmmdd-HHMMSS; an existing file is never overwritten (``-1``, ``-2``...
    is appended), since a restarted recorder with a fixed name would otherwise erase the recording it
    crashed in."""
    path = Path(str(output).replace("{time}", time.strftime("%Y%m%d-%H%M%S")))
    candidate, n = path, 0
    while candidate.exists():
        n += 1
        candidate = path.with_name(f"{path.stem}-{n}{path.suffix}")
    return candidate


class _UnbufferedFile:
    """The file handed to mcap's Writer: every write goes straight to the OS.

    mcap wraps a raw file in a BufferedWriter, which could keep the tail of a finished chunk in user space
    where a SIGKILL loses it. The Writer writes whole records at a time, so unbuffered costs few syscalls.
    """

    def __init__(self, path: Path):
        self._raw = open(path, "wb", buffering=0)

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            n = self._raw.write(view)
            view = view[n:]
        return len(data)

    def tell(self) -> int:
        return self._raw.tell()

    def flush(self) -> None:
        # Nothing is buffered here; the data is in the OS page cache, which survives the process.
        pass

    def close(self) -> None:
        self._raw.close()


@dataclass
class RecorderStats:
    messages: int = 0
    bytes: int = 0  # payload bytes written
    by_topic: dict[str, int] = field(default_factory=dict)
    dropped: dict[str, int] = field(default_factory=dict)
    queue_depth: int = 0
    elapsed_s: float = 0.0

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())


class Recorder:
    """Records key expressions of a Bus's session into one MCAP file; see the module doc."""

    def __init__(
        self,
        bus: Bus,
        output: str | os.PathLike[str],
        keys: Iterable[str] | None = None,
        *,
        chunk_size_bytes: int = DEFAULT_CHUNK_SIZE_BYTES,
        flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
        queue_size: int = DEFAULT_QUEUE_SIZE,
        compression: CompressionType = CompressionType.ZSTD,
        on_error: Callable[[str], None] | None = None,
    ):
        if not flush_interval_s > 0:
            raise ValueError(f"flush_interval_s must be positive, got {flush_interval_s}")
        if chunk_size_bytes <= 0:
            raise ValueError(f"chunk_size_bytes must be positive, got {chunk_size_bytes}")
        self.bus = bus
        self.keys = resolve_keys(default_streams() if keys is None else keys, bus.robot)
        if not self.keys:
            raise ValueError("nothing to record: give at least one stream name or key expression")
        self.output = output
        self.path: Path | None = None
        self.flush_interval_s = flush_interval_s
        self._chunk_size_bytes = chunk_size_bytes
        self._compression = compression
        self._on_error = on_error
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=queue_size)
        self._subscribers: list[zenoh.Subscriber] = []
        self._thread: threading.Thread | None = None
        self._file: _UnbufferedFile | None = None
        self._writer: Writer | None = None
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._lock = threading.Lock()
        self._messages = 0
        self._bytes = 0
        self._by_topic: dict[str, int] = {}
        self._dropped: dict[str, int] = {}
        self._started_mono_s: float | None = None
        self._stopped_mono_s: float | None = None
        self.error: str | None = None

    # --- control -----------------------------------------------------------------------------------------------
    def start(self) -> Path:
        """Open the file and subscribe; returns the path actually written."""
        self.path = expand_output_path(self.output)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = _UnbufferedFile(self.path)
        try:
            self._writer = Writer(self._file, chunk_size=self._chunk_size_bytes, compression=self._compression)
        except UnsupportedCompressionError as e:
            # mcap treats zstandard and lz4 as optional imports; an install without them (the GPU bundle installs
            # mcap with --no-deps) would otherwise lose the whole recording over a size optimisation.
            log.warning("%s: MCAP %s compression needs its package (pip install zstandard lz4); recording "
                        "uncompressed chunks instead", e, self._compression.name.lower())
            self._writer = Writer(self._file, chunk_size=self._chunk_size_bytes, compression=CompressionType.NONE)
        self._writer.start(profile="", library="umi_core.record")
        self._started_mono_s = time.monotonic()
        self._thread = threading.Thread(target=self._write_loop, name="umi-recorder", daemon=True)
        self._thread.start()
        key_exprs = [zenoh.KeyExpr(k) for k in self.keys]
        for i, key in enumerate(key_exprs):
            # A sample matching several of our key expressions is delivered to each subscriber; the first
            # subscriber whose expression includes it records it, the others skip it.
            earlier = [k for k in key_exprs[:i] if k.intersects(key)]
            self._subscribers.append(
                self.bus.session.declare_subscriber(key, lambda s, e=earlier: self._on_sample(s, e))
            )
        log.info("recording %s to %s", ", ".join(self.keys), self.path)
        return self.path

    def stop(self) -> RecorderStats:
        """Unsubscribe, write what is queued, the summary and the index; close the file."""
        for sub in self._subscribers:
            try:
                sub.undeclare()
            except Exception:  # the session may already be closed
                pass
        self._subscribers.clear()
        if self._thread is not None:
            if self._thread.is_alive():
                self._queue.put(_STOP)
            self._thread.join()
            self._thread = None
        if self._writer is not None:
            try:
                self._writer.finish()
            except Exception as exc:  # e.g. disk full; what was flushed before stays readable
                self._fail(f"cannot finish {self.path}: {exc}")
            self._writer = None
        if self._file is not None:
            try:
                self._file.close()
            except OSError as exc:
                self._fail(f"cannot close {self.path}: {exc}")
            self._file = None
        self._stopped_mono_s = time.monotonic()
        return self.stats()

    def __enter__(self) -> Recorder:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stats(self) -> RecorderStats:
        with self._lock:
            end = self._stopped_mono_s or time.monotonic()
            return RecorderStats(
                messages=self._messages,
                bytes=self._bytes,
                by_topic=dict(self._by_topic),
                dropped=dict(self._dropped),
                queue_depth=self._queue.qsize(),
                elapsed_s=end - self._started_mono_s if self._started_mono_s is not None else 0.0,
            )

    # --- Zenoh side (never blocks) -------------------------------------------------------------------------
    def _drop(self, reason: str, key: str, detail: str) -> None:
        with self._lock:
            self._dropped[reason] = self._dropped.get(reason, 0) + 1
        _rl.warning(f"record:{reason}:{key}", "not recording a sample on %s: %s", key, detail)

    def _on_sample(self, sample: zenoh.Sample, earlier: list[zenoh.KeyExpr]) -> None:
        receive_ns = now_ns()
        try:
            key_expr = sample.key_expr
            if earlier and any(k.includes(key_expr) for k in earlier):
                return
            key = str(key_expr)
            encoding = str(sample.encoding)
            schema = registry.schema_of_encoding(encoding)
            if schema is None:
                self._drop(WRONG_ENCODING, key, f"encoding {encoding!r} is not application/protobuf;<schema>")
                return
            if self.error is not None:
                self._drop(WRITER_FAILED, key, self.error)
                return
            try:
                self._queue.put_nowait((receive_ns, key, schema, sample.payload.to_bytes()))
            except queue.Full:
                self._drop(QUEUE_FULL, key, f"the writer is {self._queue.maxsize} samples behind (slow disk?)")
        except Exception:  # never let anything escape into Zenoh's thread
            log.exception("unexpected error handling a sample to record")

    # --- writer thread -----------------------------------------------------------------------------------------
    def _fail(self, text: str) -> None:
        self.error = text
        log.error("%s", text)
        if self._on_error is not None:
            try:
                self._on_error(text)
            except Exception:
                log.exception("recorder on_error callback raised")

    def _write_loop(self) -> None:
        assert self._writer is not None
        next_flush_s = time.monotonic() + self.flush_interval_s
        try:
            while True:
                try:
                    item = self._queue.get(timeout=max(0.0, next_flush_s - time.monotonic()))
                except queue.Empty:
                    item = None
                if item is _STOP:
                    return
                if item is not None:
                    self._write(*item)
                now_s = time.monotonic()
                if now_s >= next_flush_s:
                    # Finalizes the chunk in progress and hands it to the OS: a kill loses at most an interval.
                    self._writer.flush()
                    next_flush_s += self.flush_interval_s
                    if next_flush_s <= now_s:  # a slow flush: do not flush back to back to catch up
                        next_flush_s = now_s + self.flush_interval_s
        except Exception as exc:
            self._fail(f"recording to {self.path} stopped: {exc}")
            # Keep the queue from filling with samples nobody writes; they are counted as writer_failed.
            while True:
                item = self._queue.get()
                if item is _STOP:
                    return
                self._drop(WRITER_FAILED, item[1], self.error or "")

    def _write(self, receive_ns: int, key: str, schema: str, payload: bytes) -> None:
        assert self._writer is not None
        msg_type = registry.message_type_for_schema(schema)
        if msg_type is None:
            self._drop(UNKNOWN_SCHEMA, key, f"schema {schema} is not in the stream registry")
            return
        msg = msg_type()
        try:
            msg.ParseFromString(payload)
        except DecodeError as exc:
            self._drop(UNDECODABLE, key, f"not a valid {schema} ({exc})")
            return
        # MCAP: publish_time "if not available, must be set to the log time" (a sender outside the typed layer).
        publish_ns = receive_ns
        if "header" in msg_type.DESCRIPTOR.fields_by_name and msg.header.sent_ns > 0:
            publish_ns = msg.header.sent_ns
        channel_id = self._channel_ids.get(key)
        if channel_id is None:
            schema_id = self._schema_ids.get(schema)
            if schema_id is None:
                schema_id = self._writer.register_schema(
                    name=schema,
                    encoding=SchemaEncoding.Protobuf,
                    data=build_file_descriptor_set(msg_type).SerializeToString(),
                )
                self._schema_ids[schema] = schema_id
            channel_id = self._writer.register_channel(
                topic=key,
                message_encoding=MessageEncoding.Protobuf,
                schema_id=schema_id,
                metadata={"zenoh_encoding": registry.SCHEMA_ENCODING_PREFIX + schema},
            )
            self._channel_ids[key] = channel_id
        seq = msg.header.seq if "header" in msg_type.DESCRIPTOR.fields_by_name else 0
        self._writer.add_message(
            channel_id=channel_id,
            log_time=receive_ns,
            data=payload,
            publish_time=publish_ns,
            sequence=seq & 0xFFFFFFFF,  # MCAP's sequence is uint32
        )
        with self._lock:
            self._messages += 1
            self._bytes += len(payload)
            self._by_topic[key] = self._by_topic.get(key, 0) + 1


# --- reading -------------------------------------------------------------------------------------------------
class RecordedMessage(NamedTuple):
    topic: str
    schema_name: str
    log_time_ns: int
    publish_time_ns: int
    message: Message


# What a record cut short by a killed writer raises while being read: a short read (EndOfFile or a struct
# error on a partial length), a chunk whose data is incomplete (CRC, decompression), or garbage lengths.
_TRUNCATION_ERRORS: tuple[type[BaseException], ...] = (EndOfFile, struct.error, CRCValidationError, McapError)
try:
    import zstandard

    _TRUNCATION_ERRORS += (zstandard.ZstdError,)
except ImportError:  # pragma: no cover - zstandard comes with mcap
    pass


def read_messages(
    path: str | os.PathLike[str],
    topics: Iterable[str] | None = None,
    *,
    truncated: list[bool] | None = None,
) -> Iterator[RecordedMessage]:
    """Messages of an MCAP file in file order (= receive order for our recorder), decoded.

    A schema of the registry decodes to our own message class; any other protobuf schema is decoded from the
    schema stored in the file. Works on a file whose writer was killed: the summary is not needed and a
    truncated last record ends the iteration (``truncated`` — a one-element list — is set to [True] then).
    ``topics`` filters on exact keys.
    """
    wanted = set(topics) if topics is not None else None
    factory = DecoderFactory()
    decoders: dict[int, Callable[[bytes], Any]] = {}
    with open(path, "rb") as f:
        reader = NonSeekingReader(f, validate_crcs=True)
        it = reader.iter_messages(topics=list(wanted) if wanted is not None else None, log_time_order=False)
        while True:
            try:
                schema, channel, record = next(it)
            except StopIteration:
                return
            except _TRUNCATION_ERRORS as exc:
                # A killed writer leaves a record cut short at the very end: the failed read got there. Damage
                # anywhere else is an error, not a recording that merely ends early.
                if f.tell() < os.fstat(f.fileno()).st_size:
                    raise McapError(f"{path} is damaged before its end: {exc}") from exc
                log.info("%s ends in a truncated record (its writer was killed?); read up to there", path)
                if truncated is not None:
                    truncated[:] = [True]
                return
            schema_name = schema.name if schema is not None else ""
            decode = decoders.get(channel.id)
            if decode is None:
                msg_type = registry.message_type_for_schema(schema_name)
                if msg_type is not None and channel.message_encoding == MessageEncoding.Protobuf:
                    decode = msg_type.FromString
                else:
                    decode = factory.decoder_for(channel.message_encoding, schema)
                    if decode is None:
                        raise McapError(
                            f"{path}: topic {channel.topic} has encoding {channel.message_encoding!r} "
                            f"and schema {schema_name!r}, which cannot be decoded as protobuf"
                        )
                decoders[channel.id] = decode
            yield RecordedMessage(channel.topic, schema_name, record.log_time, record.publish_time,
                                  decode(record.data))


# --- replay --------------------------------------------------------------------------------------------------
@dataclass
class ReplayStats:
    published: int = 0
    by_topic: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)
    # Position in the recording (log time since its first message) and wall time since replay started.
    recording_s: float = 0.0
    elapsed_s: float = 0.0
    max_lateness_s: float = 0.0
    truncated: bool = False

    @property
    def skipped_total(self) -> int:
        return sum(self.skipped.values())


def _shift_times(msg: Message, offset_ns: int) -> None:
    """Move a message's absolute times (header.stamp_ns, trajectory waypoint times) by ``offset_ns``."""
    fields = msg.DESCRIPTOR.fields_by_name
    if "header" in fields and msg.header.stamp_ns:
        msg.header.stamp_ns += offset_ns
    if isinstance(msg, msgs.EETrajectory):
        for wp in msg.waypoints:
            wp.time_ns += offset_ns


def _matches(key_exprs: list[zenoh.KeyExpr] | None, topic: str, cache: dict[str, bool]) -> bool:
    if key_exprs is None:
        return True
    hit = cache.get(topic)
    if hit is None:
        ke = zenoh.KeyExpr(topic)
        hit = cache[topic] = any(k.includes(ke) for k in key_exprs)
    return hit


def replay(
    bus: Bus,
    path: str | os.PathLike[str],
    speed: float = 1.0,
    keys: Iterable[str] | None = None,
    restamp: bool = False,
    *,
    stop: threading.Event | None = None,
    stats: ReplayStats | None = None,
) -> ReplayStats:
    """Publish a recording back on its recorded keys with its recorded timing.

    Message i goes out at replay start + (log_time_i - log_time_0) / speed on the monotonic clock (absolute
    deadlines: no drift; a late message goes out at once, the next ones keep their schedule). The typed layer
    fills header sent_ns, seq (1, 2, ... per key), source and host afresh. With ``restamp`` the absolute times
    in the messages (header.stamp_ns, trajectory waypoint times) move by (replay start - recording start), so
    consumers that reject stale data accept them. ``keys``: stream names or key expressions to replay (default
    all). ``stop`` ends the replay early; ``stats`` (updated while running) lets another thread watch.
    """
    if not speed > 0:
        raise ValueError(f"speed must be positive, got {speed}")
    if not Path(path).is_file():
        raise FileNotFoundError(f"{path} does not exist")
    key_exprs = [zenoh.KeyExpr(k) for k in resolve_keys(keys, bus.robot)] if keys is not None else None
    stats = stats if stats is not None else ReplayStats()
    publishers: dict[str, Publisher] = {}
    skip_topics: dict[str, str] = {}
    match_cache: dict[str, bool] = {}
    first_log_ns: int | None = None
    start_mono_s = 0.0
    offset_ns = 0
    truncated: list[bool] = [False]

    def skip(reason: str, topic: str, detail: str) -> None:
        stats.skipped[reason] = stats.skipped.get(reason, 0) + 1
        _rl.warning(f"replay:{reason}:{topic}", "not replaying %s: %s", topic, detail)

    try:
        for rec in read_messages(path, truncated=truncated):
            if stop is not None and stop.is_set():
                break
            if not _matches(key_exprs, rec.topic, match_cache):
                continue
            if first_log_ns is None:
                first_log_ns = rec.log_time_ns
                start_mono_s = time.monotonic()
                offset_ns = now_ns() - first_log_ns
            pub = publishers.get(rec.topic)
            if pub is None:
                if rec.topic in skip_topics:
                    skip(skip_topics[rec.topic], rec.topic, "see above")
                    continue
                stream = registry.stream_for_key(rec.topic)
                if stream is None:
                    skip_topics[rec.topic] = UNKNOWN_TOPIC
                    skip(UNKNOWN_TOPIC, rec.topic, "the key is not one of a stream of the registry")
                    continue
                if stream.schema != rec.schema_name:
                    skip_topics[rec.topic] = SCHEMA_MISMATCH
                    skip(SCHEMA_MISMATCH, rec.topic,
                         f"recorded as {rec.schema_name}, the registry says {stream.schema}")
                    continue
                pub = publishers[rec.topic] = Publisher(bus, stream, rec.topic)
            msg = rec.message
            if restamp:
                _shift_times(msg, offset_ns)
            deadline_s = start_mono_s + (rec.log_time_ns - first_log_ns) / 1e9 / speed
            remaining_s = deadline_s - time.monotonic()
            if remaining_s > 0:
                if stop is not None:
                    if stop.wait(remaining_s):
                        break
                else:
                    time.sleep(remaining_s)
            stats.max_lateness_s = max(stats.max_lateness_s, time.monotonic() - deadline_s)
            if pub.publish(msg):
                stats.published += 1
                stats.by_topic[rec.topic] = stats.by_topic.get(rec.topic, 0) + 1
            else:
                skip(NON_FINITE, rec.topic, "the typed layer refused a non-finite message")
            stats.recording_s = (rec.log_time_ns - first_log_ns) / 1e9
            stats.elapsed_s = time.monotonic() - start_mono_s
    finally:
        for pub in publishers.values():
            try:
                pub.close()
            except Exception:
                pass
    stats.truncated = truncated[0]
    return stats


# --- service -------------------------------------------------------------------------------------------------
class RecorderService(Service):
    """Records streams of the bus to MCAP for as long as it runs."""

    class Config(ServiceConfig):
        output: str = Field(description="MCAP file to write; {time} becomes the local time YYYYmmdd-HHMMSS")
        streams: list[str] = Field(default_factory=default_streams,
                                   description="stream names or key expressions (umi/...) to record")
        chunk_size_bytes: int = Field(DEFAULT_CHUNK_SIZE_BYTES, gt=0)
        flush_interval_s: float = Field(DEFAULT_FLUSH_INTERVAL_S, gt=0,
                                        description="a killed recorder loses at most this much")
        queue_size: int = Field(DEFAULT_QUEUE_SIZE, gt=0)

        @field_validator("streams")
        @classmethod
        def _known_streams(cls, value: list[str]) -> list[str]:
            if not value:
                raise ValueError("must name at least one stream or key expression")
            try:
                resolve_keys(value, robot="*")
            except registry.UnknownStreamError as exc:
                raise ValueError(str(exc)) from None
            return value

    cfg: Config

    def setup(self) -> None:
        self.recorder = Recorder(
            self.bus,
            self.cfg.output,
            self.cfg.streams,
            chunk_size_bytes=self.cfg.chunk_size_bytes,
            flush_interval_s=self.cfg.flush_interval_s,
            queue_size=self.cfg.queue_size,
            on_error=self._on_recorder_error,
        )
        path = self.recorder.start()
        self.event(f"recording to {path}")

    def _on_recorder_error(self, text: str) -> None:
        self.state = State.STATE_DEGRADED
        self.event(text)

    def teardown(self) -> None:
        recorder = getattr(self, "recorder", None)
        if recorder is None:
            return
        st = recorder.stop()
        self.log.info("recorded %d messages (%d bytes) to %s; dropped %s", st.messages, st.bytes,
                      recorder.path, st.dropped or "none")

    def metrics(self) -> dict[str, float]:
        recorder = getattr(self, "recorder", None)
        if recorder is None:
            return {}
        st = recorder.stats()
        out = {
            "messages": st.messages,
            "bytes": st.bytes,
            "dropped": st.dropped_total,
            "queue_depth": st.queue_depth,
            "topics": len(st.by_topic),
        }
        for reason, n in st.dropped.items():
            out[f"dropped_{reason}"] = n
        return out
