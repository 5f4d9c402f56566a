"""The stream registry: the one place that says which key carries which message, with which QoS, at which rate.

Publishers, subscribers, the CLI, the recorder and the docs are all built from ``STREAMS``; nothing else in the
code base spells a key. Templates take ``{robot}`` (the robot id) and, for per-service and per-policy streams,
``{name}``.
"""

from __future__ import annotations

import enum
import re
from dataclasses import dataclass

from google.protobuf.message import Message

from umi_core import msgs

SCHEMA_ENCODING_PREFIX = "application/protobuf;"


class Priority(enum.Enum):
    """Zenoh priorities we use, highest first (names as in zenoh.Priority)."""

    REAL_TIME = "REAL_TIME"
    INTERACTIVE_HIGH = "INTERACTIVE_HIGH"
    DATA_HIGH = "DATA_HIGH"
    DATA = "DATA"
    BACKGROUND = "BACKGROUND"


@dataclass(frozen=True)
class QoS:
    priority: Priority
    # "drop": a congested link drops the sample (latest value wins); "block": the publisher waits.
    congestion: str
    # Express: send at once instead of batching with other samples (lower latency, more packets).
    express: bool
    reliable: bool = True


# Control-loop traffic: newest wins, never wait, never batch.
CONTROL = QoS(Priority.REAL_TIME, congestion="drop", express=True)
# Trajectories and announcements: rare and each one matters.
COMMAND = QoS(Priority.INTERACTIVE_HIGH, congestion="block", express=True)
# Estimates consumed by control loops.
ESTIMATE = QoS(Priority.DATA_HIGH, congestion="drop", express=True)
# Bulky sensor data: may be dropped under congestion, batched with neighbours.
BULK = QoS(Priority.DATA, congestion="drop", express=False)
# Health and bookkeeping.
HOUSEKEEPING = QoS(Priority.BACKGROUND, congestion="drop", express=False)


@dataclass(frozen=True)
class Stream:
    name: str
    key_template: str
    msg_type: type[Message]
    qos: QoS
    rate_hz: float | None
    doc: str

    @property
    def schema(self) -> str:
        """Full protobuf name, e.g. ``umi.v1.JointState``; carried in the Zenoh encoding."""
        return self.msg_type.DESCRIPTOR.full_name

    @property
    def encoding(self) -> str:
        return SCHEMA_ENCODING_PREFIX + self.schema

    @property
    def params(self) -> tuple[str, ...]:
        return tuple(re.findall(r"{(\w+)}", self.key_template))

    def key(self, **params: str) -> str:
        missing = [p for p in self.params if p not in params]
        if missing:
            raise ValueError(f"stream {self.name!r} needs {', '.join(missing)} to form its key {self.key_template!r}")
        return self.key_template.format(**{p: params[p] for p in self.params})

    def wildcard_key(self, **params: str) -> str:
        """Key expression matching this stream for any value of the parameters not given."""
        return self.key_template.format(**{p: params.get(p, "*") for p in self.params})


STREAMS: dict[str, Stream] = {
    s.name: s
    for s in (
        Stream("joints/state", "umi/{robot}/joints/state", msgs.JointState, CONTROL, 200.0,
               "q, dq, tau, IMU, foot contacts (gateway or sim -> wbc, odom, recorder)"),
        Stream("joints/command", "umi/{robot}/joints/command", msgs.JointCommand, CONTROL, 50.0,
               "18 position targets + kp/kd + mode (wbc -> gateway or sim)"),
        Stream("odom/pose", "umi/{robot}/odom/pose", msgs.BasePose, ESTIMATE, 100.0,
               "task-frame base pose, twist, source, estimated latency (odom -> wbc, policy side)"),
        Stream("ee/state", "umi/{robot}/ee/state", msgs.EEState, ESTIMATE, 50.0,
               "TCP pose in the task frame + gripper width (wbc -> policy_server)"),
        Stream("ee/trajectory", "umi/{robot}/ee/trajectory", msgs.EETrajectory, COMMAND, None,
               "absolute-time task-frame TCP poses, 1-12 Hz (policy_server -> wbc)"),
        Stream("camera/wrist", "umi/{robot}/camera/wrist", msgs.CompressedImage, BULK, 20.0,
               "wrist camera JPEG + intrinsics (gateway or sim -> policy_server)"),
        Stream("sim/truth", "umi/{robot}/sim/truth", msgs.SimTruth, ESTIMATE, 200.0,
               "ground-truth base/TCP pose and contacts (sim -> odom sim source, eval)"),
        Stream("sim/clock", "umi/{robot}/sim/clock", msgs.SimClock, ESTIMATE, 200.0,
               "simulated time, lockstep flag, real-time factor (sim -> lockstep drivers, recorder)"),
        Stream("svc/status", "umi/{robot}/svc/{name}/status", msgs.ServiceStatus, HOUSEKEEPING, 1.0,
               "health of one service (every service -> umi status)"),
        Stream("policy/info", "umi/policy/{name}/info", msgs.PolicyInfo, COMMAND, 1.0,
               "announcement of one policy server (policy_server -> robots, umi policy list)"),
    )
}

@dataclass(frozen=True)
class Queryable:
    """A request/reply endpoint (a Zenoh queryable) with typed request and reply messages."""

    name: str
    key_template: str
    request_type: type[Message]
    reply_type: type[Message]
    doc: str

    def key(self, **params: str) -> str:
        return self.key_template.format(**params)

    @property
    def request_encoding(self) -> str:
        return SCHEMA_ENCODING_PREFIX + self.request_type.DESCRIPTOR.full_name

    @property
    def reply_encoding(self) -> str:
        return SCHEMA_ENCODING_PREFIX + self.reply_type.DESCRIPTOR.full_name


QUERYABLES: dict[str, Queryable] = {
    q.name: q
    for q in (
        Queryable("sim/step", "umi/{robot}/sim/step", msgs.SimStepRequest, msgs.SimClock,
                  "lockstep mode: advance the simulator by N physics steps, reply with the sim clock"),
        Queryable("sim/perturb", "umi/{robot}/sim/perturb", msgs.SimPerturbation, msgs.SimPerturbationReply,
                  "push the base, load the EE, change friction, teleport the base (tests and demos)"),
        Queryable("wbc/policy", "umi/{robot}/wbc/policy", msgs.PolicySelect, msgs.PolicySelection,
                  "select the policy server the WBC follows (umi policy use / status)"),
    )
}

# Key expressions that are not message streams (liveliness tokens and queryables without typed messages).
SERVICE_TOKEN = "umi/{robot}/svc/{name}"
POLICY_TOKEN = "umi/policy/{name}"
CLOCK_QUERYABLE = "umi/clock/{host}/{session}"

_BY_SCHEMA = {s.schema: s.msg_type for s in STREAMS.values()}


class UnknownStreamError(KeyError):
    def __str__(self) -> str:  # KeyError would print the repr of its argument
        return str(self.args[0])


def stream(name: str) -> Stream:
    """Look a stream up by name; an unknown name is one clear error listing the known ones."""
    try:
        return STREAMS[name]
    except KeyError:
        raise UnknownStreamError(
            f"unknown stream {name!r}: known streams are {', '.join(sorted(STREAMS))} (umi_core/streams.py)"
        ) from None


def queryable(name: str) -> Queryable:
    try:
        return QUERYABLES[name]
    except KeyError:
        raise UnknownStreamError(
            f"unknown queryable {name!r}: known queryables are {', '.join(sorted(QUERYABLES))} (umi_core/streams.py)"
        ) from None


def message_type_for_schema(schema: str) -> type[Message] | None:
    return _BY_SCHEMA.get(schema)


def schema_of_encoding(encoding: str) -> str | None:
    """``application/protobuf;umi.v1.X`` -> ``umi.v1.X``; None for any other encoding."""
    if encoding.startswith(SCHEMA_ENCODING_PREFIX):
        return encoding[len(SCHEMA_ENCODING_PREFIX):]
    return None


def stream_for_key(key: str) -> Stream | None:
    """The registry stream whose template matches a concrete key (``umi/go2/joints/state`` -> joints/state)."""
    for s in STREAMS.values():
        if _template_regex(s.key_template).fullmatch(key):
            return s
    return None


def _template_regex(template: str) -> re.Pattern[str]:
    pattern = re.escape(template)
    for p in re.findall(r"{(\w+)}", template):
        pattern = pattern.replace(re.escape("{" + p + "}"), r"[^/]+")
    return re.compile(pattern)


def resolve_key(name_or_key: str, robot: str) -> tuple[str, Stream | None]:
    """What a user typed on the CLI -> (key expression, stream or None).

    A registry name (``joints/state``) becomes its key for ``robot``; anything with ``umi/`` in front is taken
    as a key expression as it is.
    """
    if name_or_key in STREAMS:
        s = STREAMS[name_or_key]
        return s.wildcard_key(robot=robot), s
    if name_or_key.startswith("umi/"):
        return name_or_key, stream_for_key(name_or_key)
    raise UnknownStreamError(
        f"{name_or_key!r} is neither a stream name ({', '.join(sorted(STREAMS))}) "
        "nor a key expression starting with umi/"
    )
