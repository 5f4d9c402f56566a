"""Motions built from minimum-jerk pieces: three channels (TCP position, TCP orientation, gripper width) on one
clock, each a sequence of pieces that continues from where the previous one ended.

- Position: quintic pieces (Hermite: position, velocity and acceleration given at both ends). With zero velocity
  and acceleration at both ends a piece is the minimum-jerk move of Flash & Hogan (1985),
  p(tau) = p0 + (p1 - p0) (10 tau^3 - 15 tau^4 + 6 tau^5), the classic model of human point-to-point reaching
  (bell-shaped speed, peak 1.875 x the mean at mid-time). A piece may end moving (a throw's release) and the next
  one starts from that state, so position, velocity and acceleration stay continuous. Planar constant-curvature
  pieces (lines and arcs along the table) carry a quintic profile of arc length; constant-velocity lines serve
  the official random generator.
- Orientation: slerp between key orientations with the minimum-jerk phase (or a linear phase: constant
  angular speed).
- Gripper: minimum-jerk ramps of the width.

With ``snap_to_grid`` every piece lasts a whole number of samples, so event times (grasp, release) are samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from umi_traj.rotations import quat_angle, quat_slerp


def min_jerk_phase(tau: np.ndarray) -> np.ndarray:
    """s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 on [0, 1]: zero velocity and acceleration at both ends."""
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))


def quintic_coefficients(p0, v0, a0, p1, v1, a1, duration_s: float) -> np.ndarray:
    """Coefficients c (6, D) of p(tau) = sum c_i tau^i, tau = t / T, meeting position, velocity and acceleration
    at both ends (any dimension D; scalars give D = 1)."""
    p0, v0, a0, p1, v1, a1 = (np.atleast_1d(np.asarray(x, dtype=np.float64)) for x in (p0, v0, a0, p1, v1, a1))
    T = float(duration_s)
    h = p1 - p0
    V0, V1, A0, A1 = v0 * T, v1 * T, a0 * T * T, a1 * T * T  # derivatives in tau units
    return np.stack(
        (
            p0,
            V0,
            0.5 * A0,
            10.0 * h - 6.0 * V0 - 4.0 * V1 - 1.5 * A0 + 0.5 * A1,
            -15.0 * h + 8.0 * V0 + 7.0 * V1 + 1.5 * A0 - A1,
            6.0 * h - 3.0 * V0 - 3.0 * V1 - 0.5 * A0 + 0.5 * A1,
        )
    )


def eval_quintic(c: np.ndarray, tau: np.ndarray, duration_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity, acceleration (per second) of a quintic at tau (n,): each (n, D)."""
    tau = np.clip(np.asarray(tau, dtype=np.float64), 0.0, 1.0)[:, None]
    T = float(duration_s)
    p = c[0] + tau * (c[1] + tau * (c[2] + tau * (c[3] + tau * (c[4] + tau * c[5]))))
    dp = c[1] + tau * (2 * c[2] + tau * (3 * c[3] + tau * (4 * c[4] + tau * 5 * c[5])))
    ddp = 2 * c[2] + tau * (6 * c[3] + tau * (12 * c[4] + tau * 20 * c[5]))
    return p, dp / T, ddp / (T * T)


class _Piece(Protocol):
    t0_s: float
    duration_s: float

    def eval(self, tau: np.ndarray) -> np.ndarray: ...


@dataclass
class QuinticPiece:
    t0_s: float
    duration_s: float
    coeffs: np.ndarray  # (6, D)

    def eval(self, tau: np.ndarray) -> np.ndarray:
        return eval_quintic(self.coeffs, tau, self.duration_s)[0]

    def end_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p, v, a = eval_quintic(self.coeffs, np.array([1.0]), self.duration_s)
        return p[0], v[0], a[0]


@dataclass
class PlanarPathPiece:
    """Constant-curvature path in a horizontal plane (line if curvature is 0) at height z, travelled with a
    quintic arc-length profile s(tau) from 0 to its length (a push along the table)."""

    t0_s: float
    duration_s: float
    start_m: np.ndarray  # (3,)
    heading_rad: float  # direction of travel at s = 0
    curvature_per_m: float  # + turns left
    s_coeffs: np.ndarray  # (6, 1)

    def _at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h, k = self.heading_rad, self.curvature_per_m
        if abs(k) < 1e-12:
            dx, dy = s * np.cos(h), s * np.sin(h)
        else:
            dx = (np.sin(h + k * s) - np.sin(h)) / k
            dy = (np.cos(h) - np.cos(h + k * s)) / k
        pos = np.stack((self.start_m[0] + dx, self.start_m[1] + dy, np.full_like(s, self.start_m[2])), axis=-1)
        heading = h + k * s
        return pos, heading

    def eval(self, tau: np.ndarray) -> np.ndarray:
        s = eval_quintic(self.s_coeffs, tau, self.duration_s)[0][:, 0]
        return self._at(s)[0]

    def end_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s, ds, dds = (x[0, 0] for x in eval_quintic(self.s_coeffs, np.array([1.0]), self.duration_s))
        pos, heading = self._at(np.array([s]))
        tangent = np.array([np.cos(heading[0]), np.sin(heading[0]), 0.0])
        normal = np.array([-np.sin(heading[0]), np.cos(heading[0]), 0.0])
        return pos[0], ds * tangent, dds * tangent + self.curvature_per_m * ds * ds * normal

    @property
    def end_heading_rad(self) -> float:
        s_end = float(eval_quintic(self.s_coeffs, np.array([1.0]), self.duration_s)[0][0, 0])
        return self.heading_rad + self.curvature_per_m * s_end


@dataclass
class SlerpPiece:
    t0_s: float
    duration_s: float
    q0: np.ndarray
    q1: np.ndarray
    linear: bool = False  # constant angular speed instead of the minimum-jerk phase

    def eval(self, tau: np.ndarray) -> np.ndarray:
        tau = np.clip(tau, 0.0, 1.0)
        phase = tau if self.linear else min_jerk_phase(tau)
        return quat_slerp(self.q0, self.q1, phase)


class Channel:
    """Pieces back to back in time; evaluating past the last piece holds its end."""

    def __init__(self) -> None:
        self.pieces: list[_Piece] = []
        self.end_s = 0.0

    def append(self, piece: _Piece) -> None:
        self.pieces.append(piece)
        self.end_s = piece.t0_s + piece.duration_s

    def evaluate(self, t_s: np.ndarray, width: int) -> np.ndarray:
        out = np.empty((len(t_s), width))
        starts = np.array([p.t0_s for p in self.pieces])
        # 1e-9 s: a sample on a knot (up to the float error of summed durations) belongs to the piece starting there.
        which = np.clip(np.searchsorted(starts, t_s + 1e-9, side="right") - 1, 0, len(self.pieces) - 1)
        for i in np.unique(which):
            sel = which == i
            p = self.pieces[i]
            out[sel] = p.eval((t_s[sel] - p.t0_s) / p.duration_s).reshape(int(sel.sum()), width)
        return out


class MotionBuilder:
    """Builds one trajectory. Every method appends to one channel and returns the time its piece ends;
    ``hold_*_until`` and ``sync`` line the channels up (e.g. close the gripper only once the arm arrived)."""

    def __init__(
        self,
        start_pos_m: np.ndarray,
        start_quat_wxyz: np.ndarray,
        start_width_m: float,
        rate_hz: float,
        snap_to_grid: bool = True,
    ) -> None:
        self.rate_hz = float(rate_hz)
        self.snap_to_grid = snap_to_grid
        self.pos = Channel()
        self.orn = Channel()
        self.grip = Channel()
        self._p = np.asarray(start_pos_m, dtype=np.float64).copy()
        self._v = np.zeros(3)
        self._a = np.zeros(3)
        self._q = np.asarray(start_quat_wxyz, dtype=np.float64).copy()
        self._w = float(start_width_m)
        self.events_s: dict[str, float] = {}

    # -- time ---------------------------------------------------------------------------------------------------
    def duration(self, duration_s: float, at_least: bool = False) -> float:
        """The piece duration actually used: a whole number of samples (at least one) when snapping, the nearest
        or (``at_least``, for durations that bound a speed) the next one up."""
        if not self.snap_to_grid:
            return float(duration_s)
        steps = duration_s * self.rate_hz
        steps = math.ceil(steps - 1e-9) if at_least else round(steps)
        return max(1, steps) / self.rate_hz

    @property
    def now_s(self) -> float:
        return max(self.pos.end_s, self.orn.end_s, self.grip.end_s)

    @property
    def position_m(self) -> np.ndarray:
        return self._p.copy()

    @property
    def orientation_wxyz(self) -> np.ndarray:
        return self._q.copy()

    @property
    def width_m(self) -> float:
        return self._w

    def mark(self, name: str, t_s: float | None = None) -> float:
        t = self.now_s if t_s is None else t_s
        self.events_s[name] = round(t, 9)
        return t

    # -- position -----------------------------------------------------------------------------------------------
    def move(self, target_m, duration_s: float, end_velocity_mps=None) -> float:
        """Quintic from the current state (position, velocity, acceleration) to ``target_m``, ending with
        ``end_velocity_mps`` (default at rest) and zero acceleration. From rest to rest: minimum jerk."""
        T = self.duration(duration_s)
        v1 = np.zeros(3) if end_velocity_mps is None else np.asarray(end_velocity_mps, dtype=np.float64)
        c = quintic_coefficients(self._p, self._v, self._a, target_m, v1, np.zeros(3), T)
        piece = QuinticPiece(self.pos.end_s, T, c)
        self.pos.append(piece)
        self._p, self._v, self._a = piece.end_state()
        return self.pos.end_s

    def line(self, target_m, duration_s: float) -> float:
        """Constant velocity to ``target_m`` (a straight quintic with equal end velocities is exactly linear):
        the official random generator's moves. Velocity jumps at the ends, by design."""
        T = self.duration(duration_s)
        target = np.asarray(target_m, dtype=np.float64)
        v = (target - self._p) / T
        c = quintic_coefficients(self._p, v, np.zeros(3), target, v, np.zeros(3), T)
        self.pos.append(QuinticPiece(self.pos.end_s, T, c))
        self._p, self._v, self._a = target, v, np.zeros(3)
        return self.pos.end_s

    def planar_path(self, heading_rad: float, curvature_per_m: float, length_m: float, duration_s: float,
                    start_speed_mps: float, end_speed_mps: float) -> PlanarPathPiece:
        """Along a line or arc in the horizontal plane from the current position, arc length with a quintic
        profile between the given speeds (zero tangential acceleration at both ends)."""
        T = self.duration(duration_s)
        c = quintic_coefficients(0.0, start_speed_mps, 0.0, length_m, end_speed_mps, 0.0, T)
        piece = PlanarPathPiece(self.pos.end_s, T, self._p.copy(), heading_rad, curvature_per_m, c)
        self.pos.append(piece)
        self._p, self._v, self._a = piece.end_state()
        return piece

    def hold_position_until(self, t_s: float) -> float:
        if t_s > self.pos.end_s + 1e-12:
            if np.linalg.norm(self._v) > 1e-9:
                raise ValueError("a hold must start at rest: end the previous move with zero velocity")
            self.move(self._p, t_s - self.pos.end_s)
        return self.pos.end_s

    # -- orientation --------------------------------------------------------------------------------------------
    def rotate(self, target_wxyz, duration_s: float, linear: bool = False) -> float:
        T = self.duration(duration_s)
        q1 = np.asarray(target_wxyz, dtype=np.float64)
        if np.dot(q1, self._q) < 0.0:
            q1 = -q1  # keep the channel sign-continuous
        self.orn.append(SlerpPiece(self.orn.end_s, T, self._q.copy(), q1, linear))
        self._q = q1
        return self.orn.end_s

    def hold_orientation_until(self, t_s: float) -> float:
        if t_s > self.orn.end_s + 1e-12:
            self.rotate(self._q, t_s - self.orn.end_s)
        return self.orn.end_s

    def rotation_angle_to(self, target_wxyz) -> float:
        return float(quat_angle(self._q, target_wxyz))

    # -- gripper ------------------------------------------------------------------------------------------------
    def grip_to(self, width_m: float, duration_s: float) -> float:
        T = self.duration(duration_s)
        c = quintic_coefficients(self._w, 0.0, 0.0, width_m, 0.0, 0.0, T)
        self.grip.append(QuinticPiece(self.grip.end_s, T, c))
        self._w = float(width_m)
        return self.grip.end_s

    def hold_grip_until(self, t_s: float) -> float:
        if t_s > self.grip.end_s + 1e-12:
            self.grip_to(self._w, t_s - self.grip.end_s)
        return self.grip.end_s

    # -- all ------------------------------------------------------------------------------------------------------
    def sync(self) -> float:
        """Hold every channel until the latest one ends; returns that time."""
        t = self.now_s
        self.hold_position_until(t)
        self.hold_orientation_until(t)
        self.hold_grip_until(t)
        return t

    def wait(self, duration_s: float) -> float:
        """Everything still for a while (a pause of the demonstrator)."""
        t = self.sync() + self.duration(duration_s)
        self.hold_position_until(t)
        self.hold_orientation_until(t)
        self.hold_grip_until(t)
        return t

    def sample(self, duration_s: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(time_s, pos_m, quat_wxyz, gripper_width_m) on the grid i / rate_hz from 0 to the end (or to
        ``duration_s``: shorter motions hold their last pose, longer ones are cut)."""
        end = self.now_s if duration_s is None else float(duration_s)
        n = int(np.floor(end * self.rate_hz + 1e-6)) + 1
        t = np.arange(n) / self.rate_hz
        for ch, name in ((self.pos, "position"), (self.orn, "orientation"), (self.grip, "gripper")):
            if not ch.pieces:
                raise ValueError(f"the motion has no {name} piece: add one (a hold) before sampling")
        pos = self.pos.evaluate(t, 3)
        quat = self.orn.evaluate(t, 4)
        width = self.grip.evaluate(t, 1)[:, 0]
        return t, pos, quat, width
