from umi_msgs.v1 import header_pb2 as _header_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class StreamStats(_message.Message):
    __slots__ = ("key", "rate_hz", "latency_p50_ms", "latency_p99_ms", "received", "lost", "dropped")
    KEY_FIELD_NUMBER: _ClassVar[int]
    RATE_HZ_FIELD_NUMBER: _ClassVar[int]
    LATENCY_P50_MS_FIELD_NUMBER: _ClassVar[int]
    LATENCY_P99_MS_FIELD_NUMBER: _ClassVar[int]
    RECEIVED_FIELD_NUMBER: _ClassVar[int]
    LOST_FIELD_NUMBER: _ClassVar[int]
    DROPPED_FIELD_NUMBER: _ClassVar[int]
    key: str
    rate_hz: float
    latency_p50_ms: float
    latency_p99_ms: float
    received: int
    lost: int
    dropped: int
    def __init__(self, key: _Optional[str] = ..., rate_hz: _Optional[float] = ..., latency_p50_ms: _Optional[float] = ..., latency_p99_ms: _Optional[float] = ..., received: _Optional[int] = ..., lost: _Optional[int] = ..., dropped: _Optional[int] = ...) -> None: ...

class ServiceStatus(_message.Message):
    __slots__ = ("header", "name", "host", "pid", "state", "uptime_s", "target_rate_hz", "loop_rate_hz", "period_jitter_p50_ms", "period_jitter_p99_ms", "overruns", "dropped", "rejected", "inputs", "metrics", "last_event")
    class State(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        STATE_UNSPECIFIED: _ClassVar[ServiceStatus.State]
        STATE_STARTING: _ClassVar[ServiceStatus.State]
        STATE_RUNNING: _ClassVar[ServiceStatus.State]
        STATE_DEGRADED: _ClassVar[ServiceStatus.State]
        STATE_STOPPING: _ClassVar[ServiceStatus.State]
    STATE_UNSPECIFIED: ServiceStatus.State
    STATE_STARTING: ServiceStatus.State
    STATE_RUNNING: ServiceStatus.State
    STATE_DEGRADED: ServiceStatus.State
    STATE_STOPPING: ServiceStatus.State
    class MetricsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    HEADER_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    HOST_FIELD_NUMBER: _ClassVar[int]
    PID_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    UPTIME_S_FIELD_NUMBER: _ClassVar[int]
    TARGET_RATE_HZ_FIELD_NUMBER: _ClassVar[int]
    LOOP_RATE_HZ_FIELD_NUMBER: _ClassVar[int]
    PERIOD_JITTER_P50_MS_FIELD_NUMBER: _ClassVar[int]
    PERIOD_JITTER_P99_MS_FIELD_NUMBER: _ClassVar[int]
    OVERRUNS_FIELD_NUMBER: _ClassVar[int]
    DROPPED_FIELD_NUMBER: _ClassVar[int]
    REJECTED_FIELD_NUMBER: _ClassVar[int]
    INPUTS_FIELD_NUMBER: _ClassVar[int]
    METRICS_FIELD_NUMBER: _ClassVar[int]
    LAST_EVENT_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    name: str
    host: str
    pid: int
    state: ServiceStatus.State
    uptime_s: float
    target_rate_hz: float
    loop_rate_hz: float
    period_jitter_p50_ms: float
    period_jitter_p99_ms: float
    overruns: int
    dropped: int
    rejected: int
    inputs: _containers.RepeatedCompositeFieldContainer[StreamStats]
    metrics: _containers.ScalarMap[str, float]
    last_event: str
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., name: _Optional[str] = ..., host: _Optional[str] = ..., pid: _Optional[int] = ..., state: _Optional[_Union[ServiceStatus.State, str]] = ..., uptime_s: _Optional[float] = ..., target_rate_hz: _Optional[float] = ..., loop_rate_hz: _Optional[float] = ..., period_jitter_p50_ms: _Optional[float] = ..., period_jitter_p99_ms: _Optional[float] = ..., overruns: _Optional[int] = ..., dropped: _Optional[int] = ..., rejected: _Optional[int] = ..., inputs: _Optional[_Iterable[_Union[StreamStats, _Mapping]]] = ..., metrics: _Optional[_Mapping[str, float]] = ..., last_event: _Optional[str] = ...) -> None: ...

class PolicyInfo(_message.Message):
    __slots__ = ("header", "name", "host", "checkpoint_sha256", "task", "frequency_hz", "obs_horizon", "output_steps", "executed_steps", "action_dt_s", "ready")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    HOST_FIELD_NUMBER: _ClassVar[int]
    CHECKPOINT_SHA256_FIELD_NUMBER: _ClassVar[int]
    TASK_FIELD_NUMBER: _ClassVar[int]
    FREQUENCY_HZ_FIELD_NUMBER: _ClassVar[int]
    OBS_HORIZON_FIELD_NUMBER: _ClassVar[int]
    OUTPUT_STEPS_FIELD_NUMBER: _ClassVar[int]
    EXECUTED_STEPS_FIELD_NUMBER: _ClassVar[int]
    ACTION_DT_S_FIELD_NUMBER: _ClassVar[int]
    READY_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    name: str
    host: str
    checkpoint_sha256: str
    task: str
    frequency_hz: float
    obs_horizon: int
    output_steps: int
    executed_steps: int
    action_dt_s: float
    ready: bool
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., name: _Optional[str] = ..., host: _Optional[str] = ..., checkpoint_sha256: _Optional[str] = ..., task: _Optional[str] = ..., frequency_hz: _Optional[float] = ..., obs_horizon: _Optional[int] = ..., output_steps: _Optional[int] = ..., executed_steps: _Optional[int] = ..., action_dt_s: _Optional[float] = ..., ready: _Optional[bool] = ...) -> None: ...

class PolicySelect(_message.Message):
    __slots__ = ("name",)
    NAME_FIELD_NUMBER: _ClassVar[int]
    name: str
    def __init__(self, name: _Optional[str] = ...) -> None: ...

class PolicySelection(_message.Message):
    __slots__ = ("header", "selected", "previous", "accepted", "reason", "live", "fallback")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    SELECTED_FIELD_NUMBER: _ClassVar[int]
    PREVIOUS_FIELD_NUMBER: _ClassVar[int]
    ACCEPTED_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    LIVE_FIELD_NUMBER: _ClassVar[int]
    FALLBACK_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    selected: str
    previous: str
    accepted: bool
    reason: str
    live: _containers.RepeatedScalarFieldContainer[str]
    fallback: str
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., selected: _Optional[str] = ..., previous: _Optional[str] = ..., accepted: _Optional[bool] = ..., reason: _Optional[str] = ..., live: _Optional[_Iterable[str]] = ..., fallback: _Optional[str] = ...) -> None: ...

class ClockSample(_message.Message):
    __slots__ = ("host", "receive_ns", "transmit_ns")
    HOST_FIELD_NUMBER: _ClassVar[int]
    RECEIVE_NS_FIELD_NUMBER: _ClassVar[int]
    TRANSMIT_NS_FIELD_NUMBER: _ClassVar[int]
    host: str
    receive_ns: int
    transmit_ns: int
    def __init__(self, host: _Optional[str] = ..., receive_ns: _Optional[int] = ..., transmit_ns: _Optional[int] = ...) -> None: ...
