"""What every source hands the service: a base pose in the task frame and when it was true."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from umi_odom.geometry import quat_to_matrix


@dataclass
class PoseMeasurement:
    stamp_ns: int  # wall clock (ns since the epoch) at which the pose was true
    position_m: np.ndarray  # (3,) base origin in the task frame
    orientation_wxyz: np.ndarray  # (4,) base frame in the task frame
    # Base velocity in the base frame; None = the source does not know it (the service then differentiates).
    linear_mps: np.ndarray | None = None
    angular_radps: np.ndarray | None = None
    reset_count: int = 0  # the source's count of task-frame jumps / re-initialisations
    extra: dict = field(default_factory=dict)


Emit = Callable[[PoseMeasurement], None]


class TwistFromPoses:
    """Base-frame twist of consecutive poses by finite differences, low-pass filtered with time constant tau_s.

    For sources that give poses only (iPhone, mocap). A gap longer than max_gap_s or a reset restarts it: a
    difference across a task-frame jump would be a huge false velocity.
    """

    def __init__(self, tau_s: float = 0.03, max_gap_s: float = 0.2):
        self.tau_s = tau_s
        self.max_gap_s = max_gap_s
        self.linear_mps = np.zeros(3)
        self.angular_radps = np.zeros(3)
        self._last: tuple[int, np.ndarray, np.ndarray, int] | None = None

    def update(self, m: PoseMeasurement) -> None:
        rot = quat_to_matrix(m.orientation_wxyz)
        last = self._last
        self._last = (m.stamp_ns, m.position_m, rot, m.reset_count)
        if last is None or last[3] != m.reset_count:
            self.linear_mps[:] = 0.0
            self.angular_radps[:] = 0.0
            return
        dt_s = (m.stamp_ns - last[0]) * 1e-9
        if not 0.0 < dt_s <= self.max_gap_s:
            return
        rot_prev = last[2]
        linear = rot_prev.T @ (m.position_m - last[1]) / dt_s
        # Relative rotation in the previous base frame, as a rotation vector (small-angle exact enough at 60+ Hz).
        rel = rot_prev.T @ rot
        angular = np.array([rel[2, 1] - rel[1, 2], rel[0, 2] - rel[2, 0], rel[1, 0] - rel[0, 1]]) / (2.0 * dt_s)
        alpha = 1.0 - math.exp(-dt_s / self.tau_s) if self.tau_s > 0 else 1.0
        self.linear_mps += alpha * (linear - self.linear_mps)
        self.angular_radps += alpha * (angular - self.angular_radps)
