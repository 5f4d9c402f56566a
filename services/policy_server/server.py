"""The diffusion policy server: camera/wrist + ee/state in, absolute-time ee/trajectory chunks out.

Compose entry::

    policy:
      host: desktop
      run: umi_policy.server:PolicyServer
      params: {checkpoint: runs/policy/latest.ckpt, device: cuda:0}   # task settings from the checkpoint

Every 1 / frequency_hz (the task's rate, from the checkpoint's ``serving`` section, the task table
umi_policy.tasks, or params):

1. The observation time t_obs is the capture stamp of the newest camera frame (``camera_latency_s`` more
   for a camera that stamps frames on arrival); with no camera in the policy, the newest ee/state's stamp.
   Stamps from another host are moved onto this host's clock by the bus's clock-offset estimate. An
   observation or TCP state older than ``input_timeout_s`` means no inference (the WBC holds at the end of
   the last chunk).
2. Histories at t_obs - k / frequency_hz: camera frames nearest those times, the TCP pose and gripper width
   interpolated from the ee/state history (so proprioception and image are time-aligned: the camera's latency
   is compensated rather than ignored). Poses are made relative to the TCP at t_obs (UMI's representation);
   the start pose (``*_wrt_start``) is the TCP when the server first served.
3. The policy predicts output_steps relative actions; they become absolute task-frame poses T_obs @ T_rel at
   t_obs + j / frequency_hz; those earlier than now + ``exec_latency_s`` are dropped (already late), and the
   next ``executed_steps`` are published, stamped with this host's clock, with this server's name as policy_id.

The server announces itself on ``policy/info`` (1 Hz; ``ready`` after a warm-up inference) and with a
liveliness token ``umi/policy/<name>``: what `umi policy list` and the robot-side selection (next) read.
Inference runs on ``device`` (CPU fallback when CUDA is absent), on a GPU by default as one CUDA graph of the
whole sampling loop (``optimize``, umi_policy.fast), optionally in bf16; nothing on the robot side needs torch.
"""

from __future__ import annotations

import collections
import hashlib
import threading
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

from umi_core import msgs
from umi_core.clock import now_ns
from umi_core.compose import ComposeError
from umi_core.service import Service, ServiceConfig, Tick
from umi_policy.announce import Announcement
from umi_policy.pose_repr import from_action, low_dim_obs, pose_from_quat
from umi_traj.trajset import resample

HISTORY_S = 3.0  # of ee/state and camera frames kept (longer than any observation window)


def sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class PolicyServer(Service):
    class Config(ServiceConfig):
        checkpoint: str = Field(description="a UMI-format .ckpt (UMI's own or `umi policy train`'s)")
        task: str | None = Field(None, description="task settings from umi_policy.tasks (default: the checkpoint's)")
        frequency_hz: float | None = Field(None, gt=0.0, le=50.0, description="inference rate (default: task's)")
        executed_steps: int | None = Field(None, ge=1, description="steps published per inference")
        device: str = Field("cuda:0", description="falls back to the CPU when CUDA is absent")
        camera: str = Field("camera/wrist", description="the camera stream (its frames feed camera0_rgb)")
        camera_latency_s: float = Field(0.0, ge=0.0, le=1.0,
                                        description="capture -> stamp, for cameras that stamp on arrival")
        exec_latency_s: float = Field(0.0, ge=0.0, le=1.0,
                                      description="actions due before now + this are dropped")
        input_timeout_s: float = Field(0.3, gt=0.0, le=5.0,
                                       description="no inference on an observation older than this")
        ema: bool = Field(True, description="the EMA weights (UMI deploys these)")
        inference_steps: int | None = Field(None, ge=1, description="DDIM denoising steps per inference (default: "
                                            "the checkpoint's, UMI's 16); fewer: faster and coarser, e.g. for a "
                                            "policy on a CPU that cannot keep its task's rate")
        optimize: Literal["none", "cuda_graph", "cuda_graph_compiled"] = Field(
            "cuda_graph", description="on a GPU, the sampling loop as one CUDA graph (umi_policy.fast); "
                                      "_compiled: over a TorchInductor-compiled copy with GEMM convolutions "
                                      "(1.6x faster at UMI's size on an H200; ~30 s more warm-up)")
        tf32: bool = Field(False, description="fp32 matmuls on TF32 tensor cores in the CUDA graph (with "
                                              "cuda_graph_compiled: 2.2x the plain graph on an H100)")
        bf16: bool = Field(False, description="encoder and U-Net under bf16 autocast")
        cpu_threads: int | None = Field(None, ge=1, description="torch's threads when inferring on the CPU "
                                        "(default: torch's own, one per core); 1 beside a simulator and a WBC "
                                        "on a small machine, so the sampler does not take every core")
        seed: int = 0

    cfg: Config

    def setup(self) -> None:
        import torch

        from umi_policy.tasks import TASKS
        from umi_policy.umi_ckpt import CheckpointError, load_policy, read_checkpoint

        cfg = self.cfg
        path = Path(cfg.checkpoint).expanduser()
        try:
            ckpt = read_checkpoint(path)
            self.policy = load_policy(ckpt, ema=cfg.ema, device="cpu")
        except CheckpointError as exc:
            raise ComposeError(f"services.{self.name}.params.checkpoint: {exc}") from None
        serving = ckpt.cfg.get("serving") or {}
        task_name = cfg.task or ckpt.cfg.get("task_name")
        settings = TASKS.get(task_name) if task_name else None
        if cfg.task and settings is None:
            raise ComposeError(f"services.{self.name}.params.task: unknown task {cfg.task!r}; use one of "
                               f"{', '.join(TASKS)}")
        self.frequency_hz = float(cfg.frequency_hz or serving.get("frequency_hz")
                                  or (settings.frequency_hz if settings else 10.0))
        pc = self.policy.cfg
        if cfg.inference_steps is not None:
            if cfg.inference_steps > pc.num_train_timesteps:
                raise ComposeError(f"services.{self.name}.params.inference_steps: {cfg.inference_steps} is more than "
                                   f"the {pc.num_train_timesteps} steps the checkpoint was trained with")
            pc.num_inference_steps = cfg.inference_steps  # read by the sampler's timesteps (warm-up, below)
        self.executed_steps = int(min(pc.horizon, cfg.executed_steps or serving.get("executed_steps")
                                      or (settings.executed_steps if settings else pc.horizon)))
        self.task_name = task_name or "custom"
        self.dt_s = 1.0 / self.frequency_hz
        self.device = torch.device(cfg.device if cfg.device.startswith("cpu") or torch.cuda.is_available()
                                   else "cpu")
        if str(self.device) != cfg.device:
            self.event(f"{cfg.device} is not available: inference on the CPU")
        if self.device.type == "cpu" and cfg.cpu_threads is not None:
            torch.set_num_threads(cfg.cpu_threads)
        self.policy.to(self.device)
        self.generator = torch.Generator(device=self.device).manual_seed(cfg.seed)
        self.sha256 = sha256_of(path)
        self.rgb_keys = list(pc.rgb_keys)
        if len(self.rgb_keys) > 1:
            raise ComposeError(f"services.{self.name}: the checkpoint has cameras {self.rgb_keys}; this server "
                               "feeds one camera stream")
        # Inputs: histories on this host's clock.
        self._lock = threading.Lock()
        self._ee: collections.deque = collections.deque()  # (t_ns, pos (3), quat (4), width)
        self._frames: collections.deque = collections.deque()  # (t_ns, jpeg bytes)
        self.bus.subscriber("ee/state", self._on_ee)
        if self.rgb_keys:
            self.bus.subscriber(cfg.camera, self._on_frame)
        self.pub = self.bus.publisher("ee/trajectory")
        self._start_pose: np.ndarray | None = None
        self.generation = 0
        self.counts = {"inferences": 0, "skipped_no_input": 0, "stale_input": 0, "dropped_late_steps": 0,
                       "bad_frames": 0}
        self.infer_ms: collections.deque = collections.deque(maxlen=200)
        self.ready = False
        self._warm_up()
        self.announcement = Announcement(self.bus, self.name, msgs.PolicyInfo(
            checkpoint_sha256=self.sha256, task=self.task_name, frequency_hz=self.frequency_hz,
            obs_horizon=pc.n_obs_steps, output_steps=pc.horizon, executed_steps=self.executed_steps,
            action_dt_s=self.dt_s, ready=self.ready))
        # The loop runs at the task's rate (the runtime reads cfg.rate_hz after setup).
        self.cfg.rate_hz = self.frequency_hz
        self.event(f"serving {path.name} ({self.task_name}: {self.frequency_hz:g} Hz, {self.executed_steps} of "
                   f"{pc.horizon} steps, {pc.num_inference_steps} DDIM steps) on {self.device}"
                   f"{' as a CUDA graph' if self.sampler.graph else ''}"
                   f"{' in bf16' if self.cfg.bf16 else ''}")

    # --- inputs (Zenoh's threads: store only) ---------------------------------------------------------------
    def _local_ns(self, header: msgs.Header) -> int:
        offset = self.bus.clock.offset_ns(header.host) if header.host != self.bus.host else 0
        return header.stamp_ns - (offset or 0)

    def _trim(self, q: collections.deque, newest_ns: int) -> None:
        while q and q[0][0] < newest_ns - HISTORY_S * 1e9:
            q.popleft()

    def _on_ee(self, m: msgs.EEState) -> None:
        p, o = m.tcp_in_task.position_m, m.tcp_in_task.orientation
        t = self._local_ns(m.header)
        with self._lock:
            if self._ee and t <= self._ee[-1][0]:
                return  # out of order: the history is kept sorted
            self._ee.append((t, (p.x, p.y, p.z), (o.w, o.x, o.y, o.z), m.gripper_width_m))
            self._trim(self._ee, t)

    def _on_frame(self, m: msgs.CompressedImage) -> None:
        t = self._local_ns(m.header) - int(self.cfg.camera_latency_s * 1e9)
        with self._lock:
            if self._frames and t <= self._frames[-1][0]:
                return
            self._frames.append((t, m.data))
            self._trim(self._frames, t)

    # --- observation ---------------------------------------------------------------------------------------
    def _decode(self, jpeg: bytes) -> np.ndarray | None:
        import cv2

        img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            self.counts["bad_frames"] += 1
            return None
        px = self.policy.cfg.image_size_px
        if img.shape[:2] != (px, px):
            img = cv2.resize(img, (px, px), interpolation=cv2.INTER_AREA)
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB).transpose(2, 0, 1).astype(np.float32) / 255.0

    def observation(self) -> tuple[dict[str, np.ndarray], np.ndarray, int] | None:
        """(obs arrays with a leading batch axis, T_obs, t_obs_ns), or None while inputs are missing."""
        pc = self.policy.cfg
        with self._lock:
            ee = list(self._ee)
            frames = list(self._frames)
        if len(ee) < 2 or (self.rgb_keys and not frames):
            return None
        t_obs = frames[-1][0] if self.rgb_keys else ee[-1][0]
        now = now_ns()
        if now - t_obs > self.cfg.input_timeout_s * 1e9 or now - ee[-1][0] > self.cfg.input_timeout_s * 1e9:
            self.counts["stale_input"] += 1  # the robot stopped sending (or the camera): hold, do not guess
            return None
        times = np.array([e[0] for e in ee], dtype=np.float64) * 1e-9
        pos = np.array([e[1] for e in ee])
        quat = np.array([e[2] for e in ee])
        width = np.array([e[3] for e in ee])
        obs: dict[str, np.ndarray] = {}
        low_h = max((h for _, h in pc.low_dim_obs.values()), default=1)
        want = t_obs * 1e-9 - self.dt_s * np.arange(low_h - 1, -1, -1)  # oldest first, t_obs last
        s = resample(times, pos, quat, width, want)
        poses = pose_from_quat(s.pos_m, s.quat_wxyz)
        t_cur = poses[-1]
        if self._start_pose is None:
            self._start_pose = t_cur
        values = low_dim_obs(poses, s.gripper_width_m, self._start_pose)  # the training's builder
        for key, (_dim, h) in pc.low_dim_obs.items():
            if key not in values:
                raise ComposeError(f"the checkpoint observes {key!r}, which this server cannot build")
            obs[key] = values[key][-h:][None].astype(np.float32)
        for key in self.rgb_keys:
            stamps = np.array([f[0] for f in frames])
            picked = []
            for k in range(pc.n_obs_steps - 1, -1, -1):
                target = t_obs - int(k * self.dt_s * 1e9)
                img = self._decode(frames[int(np.argmin(np.abs(stamps - target)))][1])
                if img is None:
                    return None
                picked.append(img)
            obs[key] = np.stack(picked)[None]
        return obs, t_cur, int(t_obs)

    # --- the loop --------------------------------------------------------------------------------------------
    def _infer(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        import time

        import torch

        t0 = time.perf_counter()
        with torch.inference_mode():
            batch = {k: torch.from_numpy(v).to(self.device) for k, v in obs.items()}
            action = self.sampler(batch, generator=self.generator)[0].float().cpu().numpy()
        self.infer_ms.append((time.perf_counter() - t0) * 1e3)
        return action

    def _warm_up(self) -> None:
        import torch

        from umi_policy.fast import Sampler

        pc = self.policy.cfg
        obs = {k: np.zeros((1, h, d), np.float32) for k, (d, h) in pc.low_dim_obs.items()}
        for key in self.rgb_keys:
            obs[key] = np.zeros((1, pc.n_obs_steps, 3, pc.image_size_px, pc.image_size_px), np.float32)
        graph = self.cfg.optimize != "none" and self.device.type == "cuda"
        example = {k: torch.from_numpy(v).to(self.device) for k, v in obs.items()}
        self.sampler = Sampler(self.policy, example, graph=graph, bf16=self.cfg.bf16,
                               compiled=graph and self.cfg.optimize == "cuda_graph_compiled",
                               tf32=graph and self.cfg.tf32)
        for _ in range(2):
            self._infer(obs)
        self.infer_ms.clear()
        self.ready = True

    def step(self, tick: Tick) -> None:
        self.announcement.tick(now_ns() * 1e-9)
        got = self.observation()
        if got is None:
            self.counts["skipped_no_input"] += 1
            return
        obs, t_cur, t_obs = got
        action = self._infer(obs)
        self.counts["inferences"] += 1
        pos, quat, width = from_action(action, t_cur)
        times = t_obs + (np.arange(len(action)) * self.dt_s * 1e9).astype(np.int64)
        keep = np.nonzero(times >= now_ns() + int(self.cfg.exec_latency_s * 1e9))[0]
        self.counts["dropped_late_steps"] += int(len(action) - len(keep))
        keep = keep[:self.executed_steps]
        if len(keep) < 2:
            return  # the whole chunk came too late
        self.generation += 1
        msg = msgs.EETrajectory(policy_id=self.name, generation=self.generation)
        for j in keep:
            wp = msg.waypoints.add(time_ns=int(times[j]), gripper_width_m=float(max(width[j], 0.0)))
            wp.tcp_in_task.position_m.x, wp.tcp_in_task.position_m.y, wp.tcp_in_task.position_m.z = pos[j]
            o = wp.tcp_in_task.orientation
            o.w, o.x, o.y, o.z = quat[j]
        self.pub.publish(msg, stamp_ns=t_obs)

    def teardown(self) -> None:
        announcement = getattr(self, "announcement", None)
        if announcement is not None:
            announcement.close()

    def metrics(self) -> dict[str, float]:
        out = {k: float(v) for k, v in self.counts.items()}
        out["generation"] = float(self.generation)
        if self.infer_ms:
            out["infer_p50_ms"], out["infer_p99_ms"] = (float(v) for v in np.percentile(self.infer_ms, [50, 99]))
        return out
