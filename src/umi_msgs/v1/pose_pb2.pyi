from umi_msgs.v1 import geometry_pb2 as _geometry_pb2
from umi_msgs.v1 import header_pb2 as _header_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class BasePose(_message.Message):
    __slots__ = ("header", "base_in_task", "base_twist", "source", "estimated_latency_s", "reset_count")
    class Source(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        SOURCE_UNSPECIFIED: _ClassVar[BasePose.Source]
        SOURCE_SIM_TRUTH: _ClassVar[BasePose.Source]
        SOURCE_IPHONE_VIO: _ClassVar[BasePose.Source]
        SOURCE_MOCAP: _ClassVar[BasePose.Source]
        SOURCE_PREDICTED: _ClassVar[BasePose.Source]
    SOURCE_UNSPECIFIED: BasePose.Source
    SOURCE_SIM_TRUTH: BasePose.Source
    SOURCE_IPHONE_VIO: BasePose.Source
    SOURCE_MOCAP: BasePose.Source
    SOURCE_PREDICTED: BasePose.Source
    HEADER_FIELD_NUMBER: _ClassVar[int]
    BASE_IN_TASK_FIELD_NUMBER: _ClassVar[int]
    BASE_TWIST_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    ESTIMATED_LATENCY_S_FIELD_NUMBER: _ClassVar[int]
    RESET_COUNT_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    base_in_task: _geometry_pb2.Pose
    base_twist: _geometry_pb2.Twist
    source: BasePose.Source
    estimated_latency_s: float
    reset_count: int
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., base_in_task: _Optional[_Union[_geometry_pb2.Pose, _Mapping]] = ..., base_twist: _Optional[_Union[_geometry_pb2.Twist, _Mapping]] = ..., source: _Optional[_Union[BasePose.Source, str]] = ..., estimated_latency_s: _Optional[float] = ..., reset_count: _Optional[int] = ...) -> None: ...

class EEState(_message.Message):
    __slots__ = ("header", "tcp_in_task", "tcp_twist", "gripper_width_m", "following_policy_id")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    TCP_IN_TASK_FIELD_NUMBER: _ClassVar[int]
    TCP_TWIST_FIELD_NUMBER: _ClassVar[int]
    GRIPPER_WIDTH_M_FIELD_NUMBER: _ClassVar[int]
    FOLLOWING_POLICY_ID_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    tcp_in_task: _geometry_pb2.Pose
    tcp_twist: _geometry_pb2.Twist
    gripper_width_m: float
    following_policy_id: str
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., tcp_in_task: _Optional[_Union[_geometry_pb2.Pose, _Mapping]] = ..., tcp_twist: _Optional[_Union[_geometry_pb2.Twist, _Mapping]] = ..., gripper_width_m: _Optional[float] = ..., following_policy_id: _Optional[str] = ...) -> None: ...

class EEWaypoint(_message.Message):
    __slots__ = ("time_ns", "tcp_in_task", "gripper_width_m")
    TIME_NS_FIELD_NUMBER: _ClassVar[int]
    TCP_IN_TASK_FIELD_NUMBER: _ClassVar[int]
    GRIPPER_WIDTH_M_FIELD_NUMBER: _ClassVar[int]
    time_ns: int
    tcp_in_task: _geometry_pb2.Pose
    gripper_width_m: float
    def __init__(self, time_ns: _Optional[int] = ..., tcp_in_task: _Optional[_Union[_geometry_pb2.Pose, _Mapping]] = ..., gripper_width_m: _Optional[float] = ...) -> None: ...

class EETrajectory(_message.Message):
    __slots__ = ("header", "policy_id", "generation", "waypoints")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    POLICY_ID_FIELD_NUMBER: _ClassVar[int]
    GENERATION_FIELD_NUMBER: _ClassVar[int]
    WAYPOINTS_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    policy_id: str
    generation: int
    waypoints: _containers.RepeatedCompositeFieldContainer[EEWaypoint]
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., policy_id: _Optional[str] = ..., generation: _Optional[int] = ..., waypoints: _Optional[_Iterable[_Union[EEWaypoint, _Mapping]]] = ...) -> None: ...
