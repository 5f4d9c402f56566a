"""Source ``sim``: the simulator's ground truth (``sim/truth``) made to look like a real odometry.

Per truth message, in this order: the task frame may jump (training's "transport", facts/wbc-training.md), the
estimate drifts (random walk in x, y, yaw), white noise is added, and the result goes into a delay line that
publishes it latency_s after the truth's stamp (stamp_ns stays the truth's time). Everything but the latency is off
by default; a seed makes a run repeatable.
"""

from __future__ import annotations

import heapq
import logging
import math
import threading
import time
from itertools import count

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from umi_core import msgs
from umi_odom.geometry import (
    matrix_to_quat,
    pose_from_msg,
    quat_to_matrix,
    rotvec_to_matrix,
    rpy_to_matrix,
)
from umi_odom.measurement import Emit, PoseMeasurement

log = logging.getLogger(__name__)


class SimSourceConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    # Default = the pose latency the WBC is trained with (facts/wbc-training.md); 0.14 reproduces the iPhone.
    latency_s: float = Field(0.010, ge=0.0, le=5.0, description="delay from the truth's stamp to publication")
    position_noise_m: float = Field(0.0, ge=0.0, description="white noise per axis, standard deviation")
    orientation_noise_rad: float = Field(0.0, ge=0.0, description="white rotation-vector noise per axis, std")
    drift_xy_m_per_sqrt_s: float = Field(0.0, ge=0.0, description="random walk of x and y: std after 1 s")
    drift_yaw_rad_per_sqrt_s: float = Field(0.0, ge=0.0, description="random walk of yaw: std after 1 s")
    jump_every_s: float | None = Field(None, gt=0.0, description="task-frame jump period (training: 4 s); None = off")
    # Training's transport noise: base position N(0, (0.1, 0.1, 0.01)) m, euler N(0, (0.01, 0.01, 0.5)) rad.
    jump_position_std_m: tuple[float, float, float] = (0.1, 0.1, 0.01)
    jump_euler_std_rad: tuple[float, float, float] = (0.01, 0.01, 0.5)
    seed: int | None = Field(None, description="None = a fresh random seed (logged, so the run can be repeated)")


class SimPerturber:
    """The jump / drift / noise model, pure and seeded (the tests drive it directly)."""

    def __init__(self, cfg: SimSourceConfig, seed: int):
        self.cfg = cfg
        self.rng = np.random.default_rng(seed)
        # Task-frame offset (rotation, translation): estimate = offset * truth. Changed only by jumps.
        self.offset_rot = np.eye(3)
        self.offset_m = np.zeros(3)
        self.drift_m = np.zeros(3)  # z stays 0: a random walk in x and y only
        self.drift_yaw_rad = 0.0
        self.reset_count = 0
        self._first_ns: int | None = None
        self._last_ns: int | None = None
        self._next_jump_ns: int | None = None

    def apply(self, stamp_ns: int, position_m: np.ndarray, rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Perturbed (position_m, rotation) of a true base pose at stamp_ns."""
        cfg = self.cfg
        if self._first_ns is None:
            self._first_ns = stamp_ns
            if cfg.jump_every_s:
                self._next_jump_ns = stamp_ns + int(cfg.jump_every_s * 1e9)
        dt_s = 0.0 if self._last_ns is None else max(0.0, (stamp_ns - self._last_ns) * 1e-9)
        self._last_ns = stamp_ns

        est_p = self.offset_rot @ position_m + self.offset_m
        est_r = self.offset_rot @ rot
        if self._next_jump_ns is not None and stamp_ns >= self._next_jump_ns:
            # The frame moves so that the base appears displaced by the transport noise, rotated about itself.
            d_p = self.rng.normal(0.0, cfg.jump_position_std_m)
            d_r = rpy_to_matrix(*self.rng.normal(0.0, cfg.jump_euler_std_rad))
            new_p, new_r = est_p + d_p, d_r @ est_r
            # offset' * truth = (new_p, new_r)  =>  offset' = new * truth^-1
            self.offset_rot = new_r @ rot.T
            self.offset_m = new_p - self.offset_rot @ position_m
            est_p, est_r = new_p, new_r
            self.reset_count += 1
            self._next_jump_ns += int(cfg.jump_every_s * 1e9)
            if self._next_jump_ns <= stamp_ns:  # truth stamps jumped far ahead: do not fire a burst of jumps
                self._next_jump_ns = stamp_ns + int(cfg.jump_every_s * 1e9)

        if dt_s > 0.0 and (cfg.drift_xy_m_per_sqrt_s or cfg.drift_yaw_rad_per_sqrt_s):
            sqrt_dt = math.sqrt(dt_s)
            self.drift_m[:2] += self.rng.normal(0.0, cfg.drift_xy_m_per_sqrt_s * sqrt_dt, 2)
            self.drift_yaw_rad += float(self.rng.normal(0.0, cfg.drift_yaw_rad_per_sqrt_s * sqrt_dt))
        if self.drift_yaw_rad:
            est_r = rpy_to_matrix(0.0, 0.0, self.drift_yaw_rad) @ est_r
        est_p = est_p + self.drift_m

        if cfg.position_noise_m:
            est_p = est_p + self.rng.normal(0.0, cfg.position_noise_m, 3)
        if cfg.orientation_noise_rad:
            est_r = rotvec_to_matrix(self.rng.normal(0.0, cfg.orientation_noise_rad, 3)) @ est_r
        return est_p, est_r


class DelayLine:
    """Items released at their due time, in due order (a heap; ties keep arrival order). Not thread-safe alone."""

    def __init__(self, max_items: int = 100_000):
        self.max_items = max_items
        self._heap: list[tuple[int, int, object]] = []
        self._order = count()
        self.overflowed = 0

    def __len__(self) -> int:
        return len(self._heap)

    def push(self, due_ns: int, item: object) -> None:
        if len(self._heap) >= self.max_items:  # nobody is draining: keep the newest, count the loss
            heapq.heappop(self._heap)
            self.overflowed += 1
        heapq.heappush(self._heap, (due_ns, next(self._order), item))

    def next_due_ns(self) -> int | None:
        return self._heap[0][0] if self._heap else None

    def pop_due(self, now_ns: int) -> list[object]:
        out = []
        while self._heap and self._heap[0][0] <= now_ns:
            out.append(heapq.heappop(self._heap)[2])
        return out


class SimSource:
    source_enum = msgs.BasePose.SOURCE_SIM_TRUTH

    def __init__(self, cfg: SimSourceConfig, bus, emit: Emit):
        self.cfg = cfg
        self._bus = bus
        self._emit = emit
        self.seed = cfg.seed if cfg.seed is not None else int(np.random.SeedSequence().entropy % 2**32)
        self.perturber = SimPerturber(cfg, self.seed)
        self.delay = DelayLine()
        self._latency_ns = int(round(cfg.latency_s * 1e9))
        self._cv = threading.Condition()
        self._stop = False
        self._thread: threading.Thread | None = None
        self.received = 0
        self.released = 0

    def start(self) -> None:
        log.info("sim source: latency %.3f s, seed %d", self.cfg.latency_s, self.seed)
        if self._latency_ns > 0:
            self._thread = threading.Thread(target=self._release_loop, name="odom-sim-delay", daemon=True)
            self._thread.start()
        self._bus.subscriber("sim/truth", self.on_truth)

    def on_truth(self, truth: msgs.SimTruth) -> None:
        """Zenoh callback thread: perturb now (in truth order), publish later."""
        self.received += 1
        stamp_ns = truth.header.stamp_ns
        position_m, quat = pose_from_msg(truth.base_in_world)
        est_p, est_r = self.perturber.apply(stamp_ns, position_m, quat_to_matrix(quat))
        tw = truth.base_twist
        m = PoseMeasurement(
            stamp_ns=stamp_ns, position_m=est_p, orientation_wxyz=matrix_to_quat(est_r),
            linear_mps=np.array([tw.linear_mps.x, tw.linear_mps.y, tw.linear_mps.z]),
            angular_radps=np.array([tw.angular_radps.x, tw.angular_radps.y, tw.angular_radps.z]),
            reset_count=self.perturber.reset_count,
        )
        if self._latency_ns <= 0:
            self.released += 1
            self._emit(m)
            return
        with self._cv:
            self.delay.push(stamp_ns + self._latency_ns, m)
            self._cv.notify()

    def _release_loop(self) -> None:
        while True:
            with self._cv:
                while not self._stop:
                    due = self.delay.next_due_ns()
                    now = time.time_ns()
                    if due is not None and due <= now:
                        break
                    # Sleep until the head is due (or a new, earlier item arrives); 0.1 s cap to notice stop.
                    self._cv.wait(0.1 if due is None else min(0.1, (due - now) * 1e-9))
                if self._stop:
                    return
                ready = self.delay.pop_due(time.time_ns())
            for m in ready:
                self.released += 1
                self._emit(m)

    def stop(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def metrics(self) -> dict[str, float]:
        return {
            "sim_received": self.received, "sim_released": self.released, "sim_pending": len(self.delay),
            "sim_delay_overflow": self.delay.overflowed, "sim_seed": self.seed,
        }
