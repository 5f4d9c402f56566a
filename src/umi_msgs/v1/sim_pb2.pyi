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
