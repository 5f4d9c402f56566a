"""All message types of package umi.v1 in one import (generated code lives in umi_msgs.v1)."""

from umi_msgs.v1.camera_pb2 import CameraIntrinsics, CompressedImage
from umi_msgs.v1.geometry_pb2 import Pose, Quaternion, Twist, Vector3
from umi_msgs.v1.header_pb2 import Header
from umi_msgs.v1.joints_pb2 import Imu, JointCommand, JointState
from umi_msgs.v1.pose_pb2 import BasePose, EEState, EETrajectory, EEWaypoint
from umi_msgs.v1.service_pb2 import ClockSample, PolicyInfo, PolicySelect, PolicySelection, ServiceStatus, StreamStats
from umi_msgs.v1.sim_pb2 import SimClock, SimPerturbation, SimPerturbationReply, SimStepRequest, SimTruth

__all__ = [
    "BasePose",
    "CameraIntrinsics",
    "ClockSample",
    "CompressedImage",
    "EEState",
    "EETrajectory",
    "EEWaypoint",
    "Header",
    "Imu",
    "JointCommand",
    "JointState",
    "PolicyInfo",
    "PolicySelect",
    "PolicySelection",
    "Pose",
    "Quaternion",
    "ServiceStatus",
    "SimClock",
    "SimPerturbation",
    "SimPerturbationReply",
    "SimStepRequest",
    "SimTruth",
    "StreamStats",
    "Twist",
    "Vector3",
]
