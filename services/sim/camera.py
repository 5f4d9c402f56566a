"""The wrist camera: renders a robot's view headless (EGL) and encodes it as JPEG, in its own thread.

The simulation loop hands over snapshots (qpos + capture stamp) and never waits: a snapshot not yet rendered is
replaced by a newer one, so a slow renderer lowers the camera rate, not the physics rate.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import mujoco
import numpy as np

from umi_core import msgs
from umi_sim.model import RobotModel

log = logging.getLogger(__name__)


@dataclass
class Snapshot:
    qpos: np.ndarray
    stamp_ns: int
    prop: tuple[np.ndarray, np.ndarray] | None = None  # the prop's position and quaternion (umi_sim.prop)


CAMERA_NICE = 10


def _yield_to_physics() -> None:
    """Run this thread (and the renderer threads it starts: Mesa's llvmpipe spawns its own, which inherit it) at a
    lower priority than the simulation loop: time-shared, 10 nice levels below the process, also when the process
    runs at SCHED_FIFO. A frame that renders late costs the camera rate; physics that steps late costs the control
    path (measured: docs/wbc_service.md)."""
    try:
        if os.sched_getscheduler(0) != os.SCHED_OTHER:  # 0 = this thread (Linux schedules threads)
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + CAMERA_NICE))
    except (OSError, AttributeError) as exc:  # not Linux, or not permitted: render at the process's priority
        log.debug("camera thread priority unchanged: %s", exc)


class WristCamera:
    """Renders ``model``'s wrist camera at width x height; ``publish(robot_index, image)`` gets each frame.

    ``blocking=True`` makes ``submit`` wait until its frame is published (lockstep mode and benchmarks: every frame
    asked for is rendered, at the simulated time it was asked for)."""

    def __init__(self, model: RobotModel, width_px: int, height_px: int, jpeg_quality: int,
                 publish: Callable[[int, msgs.CompressedImage], None], n_robots: int = 1, blocking: bool = False):
        vis = model.mj.vis.global_
        if width_px > vis.offwidth or height_px > vis.offheight:
            raise ValueError(f"camera size {width_px}x{height_px} exceeds the scene's offscreen buffer "
                             f"{vis.offwidth}x{vis.offheight} (scene.xml <visual><global offwidth/offheight>)")
        self.model = model
        self.width_px, self.height_px = width_px, height_px
        self._quality = [int(cv2.IMWRITE_JPEG_QUALITY), int(jpeg_quality)]
        self._publish = publish
        self._pending: list[Snapshot | None] = [None] * n_robots
        self._cond = threading.Condition()
        self._stop = False
        fx, fy, cx, cy = model.spec.camera.intrinsics_px(width_px, height_px)
        self._intrinsics = msgs.CameraIntrinsics(fx_px=fx, fy_px=fy, cx_px=cx, cy_px=cy, distortion_model="none")
        self.frames = 0
        self.render_ms = 0.0  # exponential average of render + encode time
        self.error: str | None = None
        self._blocking = blocking
        self._submitted = self._done = 0  # jobs handed over / finished (blocking mode waits for its own)
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, name="umi-sim-camera", daemon=True)
        self._thread.start()
        self._ready.wait(30.0)
        if self.error:
            raise RuntimeError(self.error)

    def submit(self, robot_index: int, qpos: np.ndarray, stamp_ns: int,
               prop: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        with self._cond:
            self._pending[robot_index] = Snapshot(qpos.copy(), stamp_ns,
                                                  None if prop is None else (prop[0].copy(), prop[1].copy()))
            self._submitted += 1
            mine = self._submitted
            self._cond.notify_all()
            if self._blocking:
                self._cond.wait_for(lambda: self._done >= mine or self._stop, timeout=10.0)

    def _open(self) -> bool:
        _yield_to_physics()
        # The GL context belongs to the thread that creates it: it is created and used in one thread only.
        try:
            self._renderer = mujoco.Renderer(self.model.mj, self.height_px, self.width_px)
            self._data = mujoco.MjData(self.model.mj)
            return True
        except Exception as exc:
            self.error = (f"cannot render the wrist camera headless ({exc}); install EGL (Debian: libegl1 "
                          "libgl1-mesa-dri) or set MUJOCO_GL=osmesa, or set camera_rate_hz: 0")
            return False

    def _render(self, robot_index: int, snap: Snapshot) -> None:
        t0 = time.perf_counter()
        data, renderer = self._data, self._renderer
        data.qpos[:] = snap.qpos
        if snap.prop is not None:
            data.mocap_pos[self.model.prop_mocap_id], data.mocap_quat[self.model.prop_mocap_id] = snap.prop
        mujoco.mj_kinematics(self.model.mj, data)
        mujoco.mj_camlight(self.model.mj, data)
        renderer.update_scene(data, camera=self.model.spec.camera.name)
        rgb = renderer.render()
        ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), self._quality)
        if not ok:
            log.warning("JPEG encoding of a camera frame failed")
            return
        img = msgs.CompressedImage(format="jpeg", data=jpeg.tobytes(), width_px=self.width_px,
                                   height_px=self.height_px, frame_id=self.model.spec.camera.frame_id)
        img.intrinsics.CopyFrom(self._intrinsics)
        img.header.stamp_ns = snap.stamp_ns
        self._publish(robot_index, img)
        self.frames += 1
        dt_ms = (time.perf_counter() - t0) * 1e3
        self.render_ms = dt_ms if self.frames == 1 else 0.9 * self.render_ms + 0.1 * dt_ms

    def _run(self) -> None:
        opened = self._open()
        self._ready.set()
        if not opened:
            return
        while True:
            with self._cond:
                while not self._stop and not any(p is not None for p in self._pending):
                    self._cond.wait()
                if self._stop:
                    break
                jobs = [(i, p) for i, p in enumerate(self._pending) if p is not None]
                self._pending = [None] * len(self._pending)
                submitted = self._submitted
            for robot_index, snap in jobs:
                try:
                    self._render(robot_index, snap)
                except Exception:  # a bad frame must not end the camera
                    log.exception("rendering a wrist camera frame failed")
            with self._cond:
                self._done = submitted
                self._cond.notify_all()
        self._renderer.close()

    def close(self) -> None:
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        self._thread.join(timeout=5.0)
