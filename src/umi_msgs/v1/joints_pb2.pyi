from umi_msgs.v1 import geometry_pb2 as _geometry_pb2
from umi_msgs.v1 import header_pb2 as _header_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Imu(_message.Message):
    __slots__ = ("orientation", "angular_velocity_radps", "linear_acceleration_mps2")
    ORIENTATION_FIELD_NUMBER: _ClassVar[int]
    ANGULAR_VELOCITY_RADPS_FIELD_NUMBER: _ClassVar[int]
    LINEAR_ACCELERATION_MPS2_FIELD_NUMBER: _ClassVar[int]
    orientation: _geometry_pb2.Quaternion
    angular_velocity_radps: _geometry_pb2.Vector3
    linear_acceleration_mps2: _geometry_pb2.Vector3
    def __init__(self, orientation: _Optional[_Union[_geometry_pb2.Quaternion, _Mapping]] = ..., angular_velocity_radps: _Optional[_Union[_geometry_pb2.Vector3, _Mapping]] = ..., linear_acceleration_mps2: _Optional[_Union[_geometry_pb2.Vector3, _Mapping]] = ...) -> None: ...

class JointState(_message.Message):
    __slots__ = ("header", "joint_order_crc32", "position_rad", "velocity_radps", "effort_nm", "imu", "foot_contact", "foot_force_n", "gripper_width_m")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    JOINT_ORDER_CRC32_FIELD_NUMBER: _ClassVar[int]
    POSITION_RAD_FIELD_NUMBER: _ClassVar[int]
    VELOCITY_RADPS_FIELD_NUMBER: _ClassVar[int]
    EFFORT_NM_FIELD_NUMBER: _ClassVar[int]
    IMU_FIELD_NUMBER: _ClassVar[int]
    FOOT_CONTACT_FIELD_NUMBER: _ClassVar[int]
    FOOT_FORCE_N_FIELD_NUMBER: _ClassVar[int]
    GRIPPER_WIDTH_M_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    joint_order_crc32: int
    position_rad: _containers.RepeatedScalarFieldContainer[float]
    velocity_radps: _containers.RepeatedScalarFieldContainer[float]
    effort_nm: _containers.RepeatedScalarFieldContainer[float]
    imu: Imu
    foot_contact: _containers.RepeatedScalarFieldContainer[bool]
    foot_force_n: _containers.RepeatedScalarFieldContainer[float]
    gripper_width_m: float
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., joint_order_crc32: _Optional[int] = ..., position_rad: _Optional[_Iterable[float]] = ..., velocity_radps: _Optional[_Iterable[float]] = ..., effort_nm: _Optional[_Iterable[float]] = ..., imu: _Optional[_Union[Imu, _Mapping]] = ..., foot_contact: _Optional[_Iterable[bool]] = ..., foot_force_n: _Optional[_Iterable[float]] = ..., gripper_width_m: _Optional[float] = ...) -> None: ...

class JointCommand(_message.Message):
    __slots__ = ("header", "joint_order_crc32", "mode", "position_rad", "velocity_radps", "kp", "kd", "gripper_width_m")
    class Mode(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        MODE_UNSPECIFIED: _ClassVar[JointCommand.Mode]
        MODE_POSITION: _ClassVar[JointCommand.Mode]
        MODE_DAMPING: _ClassVar[JointCommand.Mode]
    MODE_UNSPECIFIED: JointCommand.Mode
    MODE_POSITION: JointCommand.Mode
    MODE_DAMPING: JointCommand.Mode
    HEADER_FIELD_NUMBER: _ClassVar[int]
    JOINT_ORDER_CRC32_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    POSITION_RAD_FIELD_NUMBER: _ClassVar[int]
    VELOCITY_RADPS_FIELD_NUMBER: _ClassVar[int]
    KP_FIELD_NUMBER: _ClassVar[int]
    KD_FIELD_NUMBER: _ClassVar[int]
    GRIPPER_WIDTH_M_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    joint_order_crc32: int
    mode: JointCommand.Mode
    position_rad: _containers.RepeatedScalarFieldContainer[float]
    velocity_radps: _containers.RepeatedScalarFieldContainer[float]
    kp: _containers.RepeatedScalarFieldContainer[float]
    kd: _containers.RepeatedScalarFieldContainer[float]
    gripper_width_m: float
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., joint_order_crc32: _Optional[int] = ..., mode: _Optional[_Union[JointCommand.Mode, str]] = ..., position_rad: _Optional[_Iterable[float]] = ..., velocity_radps: _Optional[_Iterable[float]] = ..., kp: _Optional[_Iterable[float]] = ..., kd: _Optional[_Iterable[float]] = ..., gripper_width_m: _Optional[float] = ...) -> None: ...
