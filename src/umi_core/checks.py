"""Finiteness checks for protobuf messages, compiled once per message type.

A subscriber drops, and a publisher refuses, any message with a NaN or infinite float anywhere in it: nothing
non-finite travels towards the actuators. The check walks only the float fields of a type (found once from its
descriptor), so it costs a few microseconds for a JointState.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable

from google.protobuf.descriptor import Descriptor, FieldDescriptor
from google.protobuf.message import Message

Check = Callable[[Message], bool]

_FLOAT_TYPES = (FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT)
_cache: dict[str, Check | None] = {}


def _all_finite(values: Iterable[float]) -> bool:
    # sum() runs in C; one NaN or inf makes the sum non-finite. Finite values that overflow the sum (> 1e308)
    # are rejected too, which is what we want for physical quantities.
    return math.isfinite(sum(values))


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


def is_finite(msg: Message) -> bool:
    check = finite_check(msg.DESCRIPTOR)
    return True if check is None else check(msg)
