from umi_msgs.v1 import geometry_pb2 as _geometry_pb2
from umi_msgs.v1 import header_pb2 as _header_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class SimTruth(_message.Message):
    __slots__ = ("header", "sim_time_s", "base_in_world", "base_twist", "tcp_in_world", "foot_contact", "non_foot_contacts")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    SIM_TIME_S_FIELD_NUMBER: _ClassVar[int]
    BASE_IN_WORLD_FIELD_NUMBER: _ClassVar[int]
    BASE_TWIST_FIELD_NUMBER: _ClassVar[int]
    TCP_IN_WORLD_FIELD_NUMBER: _ClassVar[int]
    FOOT_CONTACT_FIELD_NUMBER: _ClassVar[int]
    NON_FOOT_CONTACTS_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    sim_time_s: float
    base_in_world: _geometry_pb2.Pose
    base_twist: _geometry_pb2.Twist
    tcp_in_world: _geometry_pb2.Pose
    foot_contact: _containers.RepeatedScalarFieldContainer[bool]
    non_foot_contacts: _containers.RepeatedScalarFieldContainer[str]
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., sim_time_s: _Optional[float] = ..., base_in_world: _Optional[_Union[_geometry_pb2.Pose, _Mapping]] = ..., base_twist: _Optional[_Union[_geometry_pb2.Twist, _Mapping]] = ..., tcp_in_world: _Optional[_Union[_geometry_pb2.Pose, _Mapping]] = ..., foot_contact: _Optional[_Iterable[bool]] = ..., non_foot_contacts: _Optional[_Iterable[str]] = ...) -> None: ...

class SimClock(_message.Message):
    __slots__ = ("header", "sim_time_s", "step", "lockstep", "realtime_factor")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    SIM_TIME_S_FIELD_NUMBER: _ClassVar[int]
    STEP_FIELD_NUMBER: _ClassVar[int]
    LOCKSTEP_FIELD_NUMBER: _ClassVar[int]
    REALTIME_FACTOR_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    sim_time_s: float
    step: int
    lockstep: bool
    realtime_factor: float
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., sim_time_s: _Optional[float] = ..., step: _Optional[int] = ..., lockstep: _Optional[bool] = ..., realtime_factor: _Optional[float] = ...) -> None: ...

class SimStepRequest(_message.Message):
    __slots__ = ("steps",)
    STEPS_FIELD_NUMBER: _ClassVar[int]
    steps: int
    def __init__(self, steps: _Optional[int] = ...) -> None: ...

class SimPerturbation(_message.Message):
    __slots__ = ("push", "payload", "friction", "teleport")
    class BasePush(_message.Message):
        __slots__ = ("linear_mps", "angular_radps")
        LINEAR_MPS_FIELD_NUMBER: _ClassVar[int]
        ANGULAR_RADPS_FIELD_NUMBER: _ClassVar[int]
        linear_mps: _geometry_pb2.Vector3
        angular_radps: _geometry_pb2.Vector3
        def __init__(self, linear_mps: _Optional[_Union[_geometry_pb2.Vector3, _Mapping]] = ..., angular_radps: _Optional[_Union[_geometry_pb2.Vector3, _Mapping]] = ...) -> None: ...
    class EEPayload(_message.Message):
        __slots__ = ("mass_kg",)
        MASS_KG_FIELD_NUMBER: _ClassVar[int]
        mass_kg: float
        def __init__(self, mass_kg: _Optional[float] = ...) -> None: ...
    class Friction(_message.Message):
        __slots__ = ("sliding",)
        SLIDING_FIELD_NUMBER: _ClassVar[int]
        sliding: float
        def __init__(self, sliding: _Optional[float] = ...) -> None: ...
    class BaseTeleport(_message.Message):
        __slots__ = ("offset_m", "yaw_rad")
        OFFSET_M_FIELD_NUMBER: _ClassVar[int]
        YAW_RAD_FIELD_NUMBER: _ClassVar[int]
        offset_m: _geometry_pb2.Vector3
        yaw_rad: float
        def __init__(self, offset_m: _Optional[_Union[_geometry_pb2.Vector3, _Mapping]] = ..., yaw_rad: _Optional[float] = ...) -> None: ...
    PUSH_FIELD_NUMBER: _ClassVar[int]
    PAYLOAD_FIELD_NUMBER: _ClassVar[int]
    FRICTION_FIELD_NUMBER: _ClassVar[int]
    TELEPORT_FIELD_NUMBER: _ClassVar[int]
    push: SimPerturbation.BasePush
    payload: SimPerturbation.EEPayload
    friction: SimPerturbation.Friction
    teleport: SimPerturbation.BaseTeleport
    def __init__(self, push: _Optional[_Union[SimPerturbation.BasePush, _Mapping]] = ..., payload: _Optional[_Union[SimPerturbation.EEPayload, _Mapping]] = ..., friction: _Optional[_Union[SimPerturbation.Friction, _Mapping]] = ..., teleport: _Optional[_Union[SimPerturbation.BaseTeleport, _Mapping]] = ...) -> None: ...

class SimPerturbationReply(_message.Message):
    __slots__ = ("applied", "error", "sim_time_s")
    APPLIED_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    SIM_TIME_S_FIELD_NUMBER: _ClassVar[int]
    applied: bool
    error: str
    sim_time_s: float
    def __init__(self, applied: _Optional[bool] = ..., error: _Optional[str] = ..., sim_time_s: _Optional[float] = ...) -> None: ...
