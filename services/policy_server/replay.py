"""The trajectory-replay policy (the paper's "oracle"): plays a recorded or generated TCP trajectory relative to
where the end effector is, chunked and timed exactly as a learned policy server publishes.

Compose entry::

    policy:
      host: desktop
      run: umi_policy.replay:ReplayPolicy
      params: {trajectories: toss.npz, index: 0, rate_hz: 10, horizon_s: 1.0}
      # or, with no file: one generated trajectory (umi_traj.generators, deterministic in the seed)
      params: {generate: {kind: toss, seed: 0, duration_s: 20}}

Once ``ee/state`` has arrived and ``start_after_s`` has passed, the trajectory starts from the current TCP: its
displacements and rotations, both in the task frame, are applied to the TCP's pose then (umi_traj.trajset.Anchor:
p(t) = p_tcp + traj_p(t) - traj_p(0), q(t) = traj_q(t) traj_q(0)^-1 q_tcp), so "up" in the trajectory stays up
(a toss still goes up, whatever way the gripper points; no yaw is re-aimed); then every
1 / chunk_rate_hz it publishes an EETrajectory of the next ``horizon_s`` at ``waypoint_dt_s`` spacing, absolute
times on this host's clock. After the trajectory's end it stops publishing (``done`` metric = 1); the WBC then
holds and stands.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from umi_core import msgs
from umi_core.clock import now_ns
from umi_core.compose import ComposeError
from umi_core.service import Service, ServiceConfig, Tick
from umi_policy.announce import Announcement
from umi_traj.generators import KINDS, generate
from umi_traj.trajset import Anchor, TrajectoryFormatError, TrajectorySet


class GenerateSpec(BaseModel):
    """Generate the trajectory set at start instead of reading a file (what `umi traj generate` writes)."""

    model_config = ConfigDict(extra="forbid")
    kind: str = Field(description=f"one of {', '.join(KINDS)}")
    seed: int = 0
    count: int = Field(1, ge=1)
    duration_s: float | None = Field(None, gt=0.0, description="every trajectory this long (held at the end)")


class ReplayPolicy(Service):
    class Config(ServiceConfig):
        rate_hz: float = Field(10.0, gt=0.0, le=100.0, description="chunks per second")
        trajectories: str | None = Field(None, description="a trajectory set (.npz, `umi traj generate|import`)")
        generate: GenerateSpec | None = Field(None, description="or generate the set at start")
        index: int = Field(0, ge=0, description="which trajectory of the set")
        horizon_s: float = Field(1.0, gt=0.0, description="each chunk covers this much of the future")
        waypoint_dt_s: float = Field(0.05, gt=0.0)
        start_after_s: float = Field(1.0, ge=0.0, description="wait after the first ee/state before starting")
        policy_id: str = "replay"

        @model_validator(mode="after")
        def _one_source(self):
            if (self.trajectories is None) == (self.generate is None):
                raise ValueError("give either trajectories (a file) or generate (kind, seed, ...), not both or "
                                 "neither")
            return self

    cfg: Config

    def setup(self) -> None:
        cfg = self.cfg
        if cfg.generate is not None:
            g = cfg.generate
            try:
                self.ts = generate(g.kind, count=g.count, seed=g.seed, duration_s=g.duration_s)
            except ValueError as exc:
                raise ComposeError(f"services.{self.name}.params.generate: {exc}") from None
        else:
            try:
                self.ts = TrajectorySet.load(Path(cfg.trajectories))
            except (FileNotFoundError, TrajectoryFormatError) as exc:
                raise ComposeError(f"services.{self.name}.params.trajectories: {exc}") from None
        if cfg.index >= len(self.ts):
            raise ComposeError(f"services.{self.name}.params.index: {cfg.index} is out of range, the set holds "
                               f"{len(self.ts)} trajectories")
        self.duration_s = float(self.ts.durations_s[cfg.index])
        self.ee_sub = self.bus.subscriber("ee/state")
        self.pub = self.bus.publisher("ee/trajectory")
        self._first_ee_s: float | None = None
        self._t0_s: float | None = None  # wall time of the trajectory's t = 0
        self._anchor: Anchor | None = None  # how the trajectory is played from the TCP where it started
        self.generation = 0
        self.done = False
        # Announced like a learned policy server, so a robot can follow it by name and notice when it goes.
        self.announcement = Announcement(self.bus, cfg.policy_id, msgs.PolicyInfo(
            task="replay", frequency_hz=cfg.rate_hz, output_steps=round(cfg.horizon_s / cfg.waypoint_dt_s) + 1,
            action_dt_s=cfg.waypoint_dt_s, ready=True))

    def _place(self, ee: msgs.EEState) -> None:
        p, o = ee.tcp_in_task.position_m, ee.tcp_in_task.orientation
        tcp_p, tcp_q = np.array([p.x, p.y, p.z]), np.array([o.w, o.x, o.y, o.z])
        s0 = self.ts.sample(self.cfg.index, 0.0)
        self._anchor = Anchor.at(tcp_p, tcp_q, s0.pos_m, s0.quat_wxyz)

    def step(self, tick: Tick) -> None:
        cfg = self.cfg
        self.announcement.tick(now_ns() * 1e-9)
        if self.done:
            return
        now = now_ns()
        now_s = now * 1e-9
        ee = self.ee_sub.latest
        if ee is None:
            return
        if self._first_ee_s is None:
            self._first_ee_s = now_s
        if self._t0_s is None:
            if now_s - self._first_ee_s < cfg.start_after_s:
                return
            self._place(ee)
            self._t0_s = now_s
            self.event(f"replaying trajectory {cfg.index} ({self.duration_s:.1f} s) from the current TCP")
        t_rel = now_s - self._t0_s
        if t_rel > self.duration_s:
            self.done = True
            self.event("trajectory finished")
            return
        rel = t_rel + np.arange(0.0, cfg.horizon_s + 1e-9, cfg.waypoint_dt_s)
        rel = rel[rel <= self.duration_s + cfg.waypoint_dt_s]
        s = self.ts.sample(cfg.index, rel)
        pos, quat = self._anchor.apply(s.pos_m, s.quat_wxyz)
        self.generation += 1
        msg = msgs.EETrajectory(policy_id=cfg.policy_id, generation=self.generation)
        t0_ns = int(self._t0_s * 1e9)
        for t, p, q, w in zip(rel, pos, quat, s.gripper_width_m, strict=True):
            wp = msg.waypoints.add(time_ns=t0_ns + int(round(t * 1e9)), gripper_width_m=float(w))
            wp.tcp_in_task.position_m.x, wp.tcp_in_task.position_m.y, wp.tcp_in_task.position_m.z = p
            o = wp.tcp_in_task.orientation
            o.w, o.x, o.y, o.z = q
        self.pub.publish(msg, stamp_ns=now)

    def teardown(self) -> None:
        announcement = getattr(self, "announcement", None)
        if announcement is not None:
            announcement.close()

    def metrics(self) -> dict[str, float]:
        return {"chunks": float(self.generation), "done": float(self.done),
                "progress_s": 0.0 if self._t0_s is None else min(now_ns() * 1e-9 - self._t0_s, self.duration_s)}
