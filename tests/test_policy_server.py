"""The diffusion policy server (issue 6, item 4, CPU part) in its own process, on real Zenoh: it serves a
checkpoint trained by `umi policy train`, turns ee/state into absolute-time ee/trajectory chunks at the task's
rate, announces itself (policy/info, liveliness) and stops sending when its input goes stale.

Policies trained for a few steps on scripted reaches: a low-dim-only one, and one with a camera on the built-in
small CNN encoder (timm's encoders cannot import on this machine: see tests/test_policy_model.py), which is
served from JPEG frames on camera/wrist."""

from __future__ import annotations

import hashlib
import sys
import threading
import time

import numpy as np
import pytest
from helpers import wait_for
from test_policy_train import reach_episodes

from umi_core import msgs
from umi_core.bus import Bus
from umi_core.streams import POLICY_TOKEN
from umi_policy.bench import server_process
from umi_policy.diffusion import SMALL_CNN
from umi_policy.train import train
from umi_traj.replay_buffer import write_replay_buffer

P0 = (0.1, 0.0, 0.4)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    d = tmp_path_factory.mktemp("policy")
    write_replay_buffer(d / "reach.zarr.zip", reach_episodes())
    r = train(d / "reach.zarr.zip", d / "run", task="cup", cameras=(), steps=60, batch_size=32, lr=1e-3,
              device="cpu", model_overrides={"down_dims": (32, 64)})
    return r["checkpoint"]


@pytest.fixture
def server(checkpoint, tmp_path):
    logs: list[str] = []
    with server_process(tmp_path, {"checkpoint": str(checkpoint), "device": "cpu"}, logs) as (bus, proc):
        yield bus, proc
    sys.stderr.write("".join(logs))  # pytest shows the server's log for a failed test


@pytest.fixture(scope="module")
def camera_checkpoint(tmp_path_factory):
    d = tmp_path_factory.mktemp("camera_policy")
    write_replay_buffer(d / "reach.zarr.zip", reach_episodes())  # with 16 px random frames
    r = train(d / "reach.zarr.zip", d / "run", task="cup", cameras=("camera0_rgb",), steps=20, batch_size=16,
              lr=1e-3, device="cpu", model_overrides={"down_dims": (32, 64), "encoder": SMALL_CNN})
    return r["checkpoint"]


class EEPublisher:
    """ee/state at 50 Hz, as the WBC publishes it, until stopped."""

    def __init__(self, bus: Bus):
        self.pub = bus.publisher("ee/state")
        self.running = threading.Event()
        self.running.set()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while self.running.is_set():
            m = msgs.EEState(gripper_width_m=0.05)
            m.tcp_in_task.position_m.x, m.tcp_in_task.position_m.y, m.tcp_in_task.position_m.z = P0
            m.tcp_in_task.orientation.w = 1.0
            self.pub.publish(m)
            time.sleep(0.02)

    def stop(self):
        self.running.clear()
        self.thread.join()

    def __enter__(self) -> EEPublisher:
        return self

    def __exit__(self, *_exc) -> None:
        self.stop()


def test_server_publishes_timed_chunks_announces_itself_and_stops_on_stale_input(server, checkpoint):
    bus, proc = server
    chunks: list[tuple[int, msgs.EETrajectory]] = []
    infos: list[msgs.PolicyInfo] = []
    bus.subscriber("ee/trajectory", lambda m: chunks.append((time.time_ns(), m)))
    bus.subscriber("policy/info", infos.append, name="policy")
    with EEPublisher(bus):
        wait_for(lambda: len(chunks) >= 4, 90.0, what="four trajectory chunks")
    for _received_ns, m in chunks:
        assert m.policy_id == "policy"
        t = np.array([w.time_ns for w in m.waypoints])
        # cup: 5 Hz, 8 of 16 steps executed; action j is due at t_obs + j / 5 Hz; none already past when sent.
        assert 2 <= len(t) <= 8 and np.allclose(np.diff(t), 0.2e9, atol=1e3)
        assert t[0] >= m.header.stamp_ns and t[0] >= m.header.sent_ns - 1e6
        pos = np.array([[w.tcp_in_task.position_m.x, w.tcp_in_task.position_m.y, w.tcp_in_task.position_m.z]
                        for w in m.waypoints])
        q = np.array([[w.tcp_in_task.orientation.w, w.tcp_in_task.orientation.x, w.tcp_in_task.orientation.y,
                       w.tcp_in_task.orientation.z] for w in m.waypoints])
        assert np.isfinite(pos).all() and np.linalg.norm(pos - P0, axis=-1).max() < 0.5  # relative to the TCP
        assert np.allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-6)
        assert all(0.0 <= w.gripper_width_m < 0.2 for w in m.waypoints)
    gens = [m.generation for _, m in chunks]
    assert gens == sorted(gens) and len(set(gens)) == len(gens)
    rate_hz = (len(chunks) - 1) / ((chunks[-1][0] - chunks[0][0]) * 1e-9)
    assert 2.0 < rate_hz < 8.0, rate_hz  # 5 Hz (coarse: a loaded CI machine)
    # Stale input: no fresh ee/state, so every action would be late: nothing more is sent.
    time.sleep(1.0)
    n = len(chunks)
    time.sleep(1.5)
    assert len(chunks) == n
    # Announced: policy/info with the checkpoint's hash and settings, ready after warm-up; a liveliness token.
    wait_for(lambda: infos, 5.0, what="policy/info")
    info = infos[-1]
    with open(checkpoint, "rb") as f:
        sha = hashlib.sha256(f.read()).hexdigest()
    assert (info.name, info.checkpoint_sha256, info.task, info.ready) == ("policy", sha, "cup", True)
    assert (info.frequency_hz, info.output_steps, info.executed_steps) == (5.0, 16, 8)
    tokens = list(bus.session.liveliness().get(POLICY_TOKEN.format(name="*"), timeout=2.0))
    assert any(str(r.ok.key_expr) == POLICY_TOKEN.format(name="policy") for r in tokens if r.ok is not None)
    assert proc.poll() is None


def test_a_camera_policy_is_served_from_wrist_frames(camera_checkpoint, tmp_path):
    """No chunk without camera frames; chunks once JPEG frames come (32 px, resized to the policy's 16 px); an
    undecodable frame is counted, and serving goes on."""
    import cv2

    logs: list[str] = []
    statuses: list[msgs.ServiceStatus] = []
    chunks: list[msgs.EETrajectory] = []
    with server_process(tmp_path, {"checkpoint": str(camera_checkpoint), "device": "cpu"}, logs) as (bus, proc):
        bus.subscriber("ee/trajectory", chunks.append)
        bus.subscriber("svc/status", statuses.append, name="policy")
        cam = bus.publisher("camera/wrist")
        ee = EEPublisher(bus)
        rng = np.random.default_rng(0)

        def metric(name: str) -> float:
            return statuses[-1].metrics.get(name, 0.0) if statuses else 0.0

        try:
            wait_for(lambda: metric("skipped_no_input") >= 3, 90.0, what="the server waiting for frames")
            assert not chunks  # ee/state alone is not an observation of a camera policy
            cam.publish(msgs.CompressedImage(format="jpeg", data=b"not a jpeg", width_px=32, height_px=32))
            wait_for(lambda: metric("bad_frames") >= 1, 10.0, what="the undecodable frame counted")
            assert not chunks
            deadline = time.monotonic() + 60.0
            while len(chunks) < 3 and time.monotonic() < deadline:
                ok, jpeg = cv2.imencode(".jpg", rng.integers(0, 255, (32, 32, 3), dtype=np.uint8))
                cam.publish(msgs.CompressedImage(format="jpeg", data=jpeg.tobytes(), width_px=32, height_px=32))
                time.sleep(1 / 15)
            wait_for(lambda: metric("inferences") >= 3, 10.0, what="the inferences counted")
        finally:
            ee.stop()
        sys.stderr.write("".join(logs))
        assert len(chunks) >= 3 and proc.poll() is None
        for m in chunks:
            pos = np.array([[w.tcp_in_task.position_m.x, w.tcp_in_task.position_m.y, w.tcp_in_task.position_m.z]
                            for w in m.waypoints])
            # Relative to the TCP (identity orientation: offsets in the task frame), within the demonstrated range:
            # the reaches span +-0.2 m per axis, so +-0.4 m relative (DDIM clips to the normaliser's range).
            assert np.isfinite(pos).all() and np.abs(pos - P0).max() < 0.41


def test_the_denoising_steps_are_a_serving_parameter(checkpoint, tmp_path):
    """params.inference_steps: the sampler's DDIM steps (fewer than the checkpoint's 16 where a CPU cannot keep
    the task's rate); more than the checkpoint was trained with is refused, naming the parameter."""
    logs: list[str] = []
    statuses: list[msgs.ServiceStatus] = []
    chunks: list[msgs.EETrajectory] = []
    params = {"checkpoint": str(checkpoint), "device": "cpu", "inference_steps": 2}
    with server_process(tmp_path, params, logs) as (bus, proc):
        bus.subscriber("ee/trajectory", chunks.append)
        bus.subscriber("svc/status", statuses.append, name="policy")
        with EEPublisher(bus):
            wait_for(lambda: len(chunks) >= 2, 90.0, what="two trajectory chunks")
        assert proc.poll() is None
    events = "".join(logs) + "".join(s.last_event for s in statuses)
    assert "16 steps, 2 DDIM steps) on cpu" in events, events[-2000:]
    logs.clear()
    with server_process(tmp_path, {**params, "inference_steps": 51}, logs) as (_bus, proc):
        proc.wait(timeout=90)
    assert proc.returncode != 0
    assert "params.inference_steps: 51 is more than the 50 steps" in "".join(logs), "".join(logs)[-2000:]
