"""Finiteness checks for protobuf messages, compiled once per message type.

A subscriber drops, and a publisher refuses, any message with a NaN or infinite float anywhere in it: nothing
non-finite travels towards the actuators. The check walks only the float fields of a type (found once from its
descriptor), so it costs a few microseconds for a JointState. The bus hot path first runs a byte scan of the
serialised payload (below), compiled where it could be built (src/umi_core/_wire.c).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterable

from google.protobuf.descriptor import Descriptor, FieldDescriptor
from google.protobuf.message import DecodeError, Message

from umi_core.msgs import Header as _Header

Check = Callable[[Message], bool]

_FLOAT_TYPES = (FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT)
_cache: dict[str, Check | None] = {}


def _all_finite(values: Iterable[float]) -> bool:
    # sum() runs in C; one NaN or inf makes the sum non-finite. Only when it is (or huge finite values overflow
    # it) do we look at the values one by one.
    return math.isfinite(sum(values)) or all(map(math.isfinite, values))


def _is_repeated(field: FieldDescriptor) -> bool:
    # FieldDescriptor.label is deprecated in protobuf 7; is_repeated replaced it.
    return field.is_repeated


def _field_check(field: FieldDescriptor) -> Check | None:
    name = field.name
    if field.type in _FLOAT_TYPES:
        if _is_repeated(field):
            return lambda m: _all_finite(getattr(m, name))
        return lambda m: math.isfinite(getattr(m, name))
    if field.type != FieldDescriptor.TYPE_MESSAGE:
        return None
    entry = field.message_type
    if entry.GetOptions().map_entry:
        value = entry.fields_by_name["value"]
        if value.type in _FLOAT_TYPES:
            return lambda m: _all_finite(getattr(m, name).values())
        if value.type == FieldDescriptor.TYPE_MESSAGE:
            sub = finite_check(value.message_type)
            if sub is not None:
                return lambda m: all(sub(v) for v in getattr(m, name).values())
        return None
    sub = finite_check(entry)
    if sub is None:
        return None
    if _is_repeated(field):
        return lambda m: all(sub(v) for v in getattr(m, name))
    return lambda m: (not m.HasField(name)) or sub(getattr(m, name))


def finite_check(descriptor: Descriptor) -> Check | None:
    """A function telling whether every float in a message of this type is finite; None if it has no floats."""
    key = descriptor.full_name
    if key not in _cache:
        _cache[key] = None  # guards recursive message types
        checks = [c for c in (_field_check(f) for f in descriptor.fields) if c is not None]
        if not checks:
            _cache[key] = None
        elif len(checks) == 1:
            _cache[key] = checks[0]
        else:
            _cache[key] = lambda m: all(c(m) for c in checks)
    return _cache[key]


# A non-finite IEEE-754 value has all exponent bits set. In its little-endian wire bytes (protobuf's fixed64 /
# fixed32) that means: a double ends in 0x7F or 0xFF preceded by a byte >= 0xF0; a float ends in 0x7F or 0xFF
# preceded by a byte >= 0x80. A payload region with no such byte pair cannot hold a non-finite value, whatever its
# layout. The scan finds the candidate last bytes with bytes.find (C) and looks at the byte before each: ~1 us for
# a JointState of measured values, against ~15 us for the field walk, which runs only for the payloads where the
# pair appears by chance (~15 % of JointStates of random doubles; the looser float pattern is used only for types
# with float fields). The leading Header (field 1 of every stream message) is skipped: it has no floats, but its
# varint timestamps make such pairs often.
_DOUBLE_FIRST_MIN, _FLOAT_FIRST_MIN = 0xF0, 0x80


def _has_float32(descriptor: Descriptor, seen: set[str] | None = None) -> bool:
    seen = set() if seen is None else seen
    if descriptor.full_name in seen:
        return False
    seen.add(descriptor.full_name)
    for f in descriptor.fields:
        if f.type == FieldDescriptor.TYPE_FLOAT:
            return True
        if f.type == FieldDescriptor.TYPE_MESSAGE and _has_float32(f.message_type, seen):
            return True
    return False


# The byte-level functions, in Python: the reference, and the fallback where the compiled ones (below) are absent.
def _py_payload_may_be_non_finite(payload: bytes, start: int = 0, doubles_only: bool = False) -> bool:
    first_min = _DOUBLE_FIRST_MIN if doubles_only else _FLOAT_FIRST_MIN
    for last_byte in (0x7F, 0xFF):
        i = payload.find(last_byte, start + 1)
        while i != -1:
            if payload[i - 1] >= first_min:
                return True
            i = payload.find(last_byte, i + 1)
    return False


def _py_after_header(payload: bytes) -> int:
    """Offset just past a leading Header field (tag 0x0A, length < 128), or 0 if there is none."""
    if len(payload) > 1 and payload[0] == 0x0A and payload[1] < 0x80:
        return 2 + payload[1]
    return 0


def _py_body_may_be_non_finite(payload: bytes, doubles_only: bool = False) -> bool:
    """``payload_may_be_non_finite`` past a leading Header (which holds no floats)."""
    return _py_payload_may_be_non_finite(payload, _py_after_header(payload), doubles_only)


def _py_read_header(payload: bytes) -> tuple[int, int, str, str] | None:
    """``(sent_ns, seq, source, host)`` of a leading Header (length < 128), or None where there is none or it
    does not decode: then the caller reads the decoded message's header."""
    end = _py_after_header(payload)
    if not end or end > len(payload):
        return None
    try:
        h = _Header.FromString(payload[2:end])
    except DecodeError:
        return None
    return h.sent_ns, h.seq, h.source, h.host


PYTHON_WIRE = {"after_header": _py_after_header, "payload_may_be_non_finite": _py_payload_may_be_non_finite,
               "body_may_be_non_finite": _py_body_may_be_non_finite, "read_header": _py_read_header}

# The same four compiled (src/umi_core/_wire.c, built by `pip install`; optional): on the bus hot path they take a
# few µs of a round trip instead of ~25 (docs/bus.md); tests/test_checks.py holds both to the same answers.
# UMI_PURE_PYTHON=1 keeps the compiled ones out (to rule them out when chasing a bug; a test runs the bus so).
try:
    if os.environ.get("UMI_PURE_PYTHON", "") not in ("", "0"):
        raise ImportError("UMI_PURE_PYTHON is set")
    from umi_core import _wire
except ImportError:  # not built (no C compiler, or a source tree on PYTHONPATH): the Python versions serve
    _wire = None
_impl = PYTHON_WIRE if _wire is None else vars(_wire)
COMPILED = _wire is not None
after_header: Callable[[bytes], int] = _impl["after_header"]
payload_may_be_non_finite: Callable[..., bool] = _impl["payload_may_be_non_finite"]
body_may_be_non_finite: Callable[..., bool] = _impl["body_may_be_non_finite"]
read_header: Callable[[bytes], tuple[int, int, str, str] | None] = _impl["read_header"]

WireCheck = Callable[[Message, bytes], bool]
Scan = Callable[[bytes, bool], bool]


def _scan_all(payload: bytes, doubles_only: bool) -> bool:
    return payload_may_be_non_finite(payload, 0, doubles_only)


def wire_check_parts(descriptor: Descriptor, skip_header: bool = False) -> tuple[Scan, Check, bool] | None:
    """``(scan, walk, doubles_only)``, the parts of ``wire_finite_check`` for a hot path that inlines them
    (a Python call less per message): finite = ``not scan(payload, doubles_only) or walk(msg)``.
    None if the type has no floats."""
    walk = finite_check(descriptor)
    if walk is None:
        return None
    # skip_header only for types with a Header as field 1: in another type, a field 1 may hold floats.
    return (body_may_be_non_finite if skip_header else _scan_all), walk, not _has_float32(descriptor)


def wire_finite_check(descriptor: Descriptor, skip_header: bool = False) -> WireCheck | None:
    """``check(msg, payload)``: whether ``msg``, serialised as ``payload``, is finite: the byte scan first (past a
    leading Header with ``skip_header``), the field walk only where the scan cannot rule a non-finite value out.
    None if the type has no floats."""
    parts = wire_check_parts(descriptor, skip_header)
    if parts is None:
        return None
    scan, walk, doubles_only = parts

    def check(msg: Message, payload: bytes) -> bool:
        return not scan(payload, doubles_only) or walk(msg)

    return check


def is_finite_wire(msg: Message, payload: bytes, skip_header: bool = False) -> bool:
    check = wire_finite_check(msg.DESCRIPTOR, skip_header)
    return True if check is None else check(msg, payload)


def is_finite(msg: Message) -> bool:
    check = finite_check(msg.DESCRIPTOR)
    return True if check is None else check(msg)
