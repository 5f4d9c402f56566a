"""The odometry service: one source (sim truth, iPhone ARKit, OptiTrack NatNet) -> ``odom/pose``.

Compose entry::

    odom:
      host: robot
      run: umi_odom.service:OdomService
      params: {source: iphone, iphone: {port: 5555}, compensation: {enabled: false}}

Each accepted measurement is published at once as a BasePose (header.stamp_ns = when the pose was true). With
compensation enabled the pose is first forward-integrated to now with the robot's own gyro and leg kinematics
(``joints/state``) and published as SOURCE_PREDICTED, stamped now; a measurement that cannot be predicted (no or
stale joint states) goes out as measured, with its own source, and the reason is counted.
"""

from __future__ import annotations

import threading
import time
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from umi_core import msgs
from umi_core.compose import ComposeError
from umi_core.service import Service, ServiceConfig
from umi_odom.compensation import CompensationConfig
from umi_odom.geometry import set_pose, set_twist
from umi_odom.iphone import IphoneSourceConfig
from umi_odom.measurement import PoseMeasurement, TwistFromPoses
from umi_odom.natnet import NatNetSourceConfig
from umi_odom.sim_source import SimSourceConfig


class OdomService(Service):
    class Config(ServiceConfig):
        source: Literal["sim", "iphone", "natnet"] = Field(description="where the pose comes from")
        sim: SimSourceConfig = Field(default_factory=SimSourceConfig)
        iphone: IphoneSourceConfig = Field(default_factory=IphoneSourceConfig)
        natnet: NatNetSourceConfig = Field(default_factory=NatNetSourceConfig)
        compensation: CompensationConfig = Field(default_factory=CompensationConfig)

        @model_validator(mode="after")
        def _event_driven(self):
            if self.rate_hz is not None:
                raise ValueError("rate_hz is not used: odom publishes each measurement as it arrives; remove it")
            return self

    cfg: Config

    def setup(self) -> None:
        cfg = self.cfg
        self.pub = self.bus.publisher("odom/pose")
        self._msg = msgs.BasePose()
        self._lock = threading.Lock()  # sources call from their own threads; one message object is reused
        self._twist = TwistFromPoses()
        self.published = 0
        self.published_predicted = 0
        self.handler_errors = 0
        self.last_latency_s = 0.0
        self.compensator = None
        if cfg.compensation.enabled:
            from umi_odom.compensation import Compensator
            from umi_robots import load_spec

            try:
                spec = load_spec(cfg.compensation.robot_model)
            except ValueError as exc:
                raise ComposeError(f"services.{self.name}.params.compensation.robot_model: {exc}") from None
            self.compensator = Compensator(spec, cfg.compensation)
            self.bus.subscriber("joints/state", self.compensator.on_joint_state)
        if cfg.source == "sim":
            from umi_odom.sim_source import SimSource

            self.source = SimSource(cfg.sim, self.bus, self.on_measurement)
        elif cfg.source == "iphone":
            from umi_odom.iphone import IphoneSource

            self.source = IphoneSource(cfg.iphone, self.on_measurement)
        else:
            from umi_odom.natnet import NatNetSource

            self.source = NatNetSource(cfg.natnet, self.on_measurement)
        self.source.start()

    def teardown(self) -> None:
        source = getattr(self, "source", None)
        if source is not None:
            source.stop()

    def on_measurement(self, m: PoseMeasurement) -> None:
        """Called by the source (its thread) with each accepted pose; never raises into the source."""
        try:
            with self._lock:
                self._publish(m)
        except Exception as exc:
            self.handler_errors += 1
            self.event(f"publishing a pose failed ({exc!r}); the service goes on")  # logged at most every 10 s

    def _publish(self, m: PoseMeasurement) -> None:
        msg = self._msg
        source = self.source.source_enum
        stamp_ns, position_m, orientation = m.stamp_ns, m.position_m, m.orientation_wxyz
        linear, angular = m.linear_mps, m.angular_radps
        if linear is None or angular is None:
            self._twist.update(m)
            linear, angular = self._twist.linear_mps, self._twist.angular_radps
        now_ns = time.time_ns()
        latency_s = (now_ns - stamp_ns) * 1e-9
        if self.compensator is not None:
            predicted, why_not = self.compensator.predict(stamp_ns, position_m, orientation, now_ns)
            if predicted is not None:
                position_m, orientation = predicted
                stamp_ns = now_ns
                source = msgs.BasePose.SOURCE_PREDICTED
                v, w = self.compensator.latest_twist()
                linear, angular = v, w
                # The newest information in a prediction is the last joint state: its age is the latency left.
                latency_s = max(0.0, (now_ns - self.compensator.newest_stamp_ns()) * 1e-9)
                self.published_predicted += 1
            elif why_not:
                self.event(f"published a pose uncompensated: {why_not.replace('_', ' ')}")
        set_pose(msg.base_in_task, position_m, orientation)
        set_twist(msg.base_twist, linear, angular)
        msg.source = source
        msg.estimated_latency_s = latency_s
        msg.reset_count = m.reset_count
        if self.pub.publish(msg, stamp_ns=stamp_ns):
            self.published += 1
            self.last_latency_s = latency_s

    def metrics(self) -> dict[str, float]:
        out = {"published": self.published, "published_predicted": self.published_predicted,
               "handler_errors": self.handler_errors, "last_latency_s": self.last_latency_s}
        out.update(self.source.metrics())
        if self.compensator is not None:
            out.update(self.compensator.metrics())
        return {k: float(v) for k, v in out.items() if np.isfinite(v)}
