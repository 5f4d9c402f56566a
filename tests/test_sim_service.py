"""The simulator service in lockstep mode: deterministic stepping, control latency, perturbations, several robots."""

from __future__ import annotations

import json
import time

import cv2
import numpy as np
import pytest
from helpers import wait_for
from sim_helpers import Sim

from umi_core import msgs
from umi_core.bus import QueryError
from umi_robots import load_spec

SPEC = load_spec()

@pytest.fixture
def lockstep_sim(tmp_path):
    sim = Sim(tmp_path, "{backend: mujoco, lockstep: true, camera_rate_hz: 10, control_latency_s: 0.02}")
    try:
        sim.wait_ready()
        yield sim
    finally:
        print(sim.close())


def _push(vx: float) -> msgs.SimPerturbation:
    p = msgs.SimPerturbation()
    p.push.linear_mps.x = vx
    return p


def test_lockstep_publishes_on_simulated_time_and_is_deterministic(tmp_path, lockstep_sim):
    sim = lockstep_sim
    states, truths, images = [], [], []
    state_sub = sim.bus.subscriber("joints/state", callback=states.append)
    sim.bus.subscriber("sim/truth", callback=truths.append)
    image_sub = sim.bus.subscriber("camera/wrist", callback=images.append)
    time.sleep(0.3)
    start = sim.step(1)
    clock = sim.step(200)
    assert clock.lockstep and clock.step == start.step + 200
    assert clock.sim_time_s == pytest.approx(start.sim_time_s + 1.0)
    # joints/state and camera/wrist drop under congestion (newest wins): a burst of 200 messages in a fraction of a
    # second may lose some, which the seq gaps count. Received + lost is what was published.
    wait_for(lambda: state_sub.stats.received + state_sub.stats.lost >= 200
             and image_sub.stats.received + image_sub.stats.lost >= 10, 10.0, what="a simulated second of messages")
    assert len(states) >= 180 and len(images) >= 5
    # Stamps are simulated time: multiples of the 5 ms physics step.
    steps = np.diff(np.array([m.header.stamp_ns for m in states[-180:]]))
    assert (steps % 5_000_000 == 0).all() and np.mean(steps == 5_000_000) > 0.9
    # Camera frames: JPEG of the configured size, stamped on simulated time at 10 Hz.
    img = cv2.imdecode(np.frombuffer(images[-1].data, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (224, 224, 3) and images[-1].intrinsics.fx_px == pytest.approx(112.0)
    assert (images[-1].header.stamp_ns - images[-2].header.stamp_ns) % 100_000_000 == 0

    # Same perturbation at the same step in a second simulator: the same state, bit for bit.
    # (Steps so far: 1 in wait_ready, 1 + 200 here.)
    # sim/truth, too, drops under congestion: the burst's last message may be the one lost, so the two runs are
    # compared at the latest simulated time that both delivered after the push.
    pushed_s = clock.sim_time_s
    sim.perturb(_push(0.5))
    end = sim.step(100)
    wait_for(lambda: truths and truths[-1].sim_time_s > end.sim_time_s - 0.1, 10.0, what="the run's last truths")
    other = Sim(tmp_path, "{backend: mujoco, lockstep: true, camera_rate_hz: 0}", robot="lock2")
    try:
        other.wait_ready()  # 1 step
        other_truths = []
        other.bus.subscriber("sim/truth", callback=other_truths.append)
        time.sleep(0.3)
        other.step(201)
        other.perturb(_push(0.5))
        other.step(100)
        wait_for(lambda: other_truths and other_truths[-1].sim_time_s > end.sim_time_s - 0.1, 10.0,
                 what="the second run's last truths")
        first = {round(t.sim_time_s, 6): t.base_in_world for t in truths if t.sim_time_s > pushed_s}
        second = {round(t.sim_time_s, 6): t.base_in_world for t in other_truths if t.sim_time_s > pushed_s}
        both = sorted(set(first) & set(second))
        assert both and both[-1] > end.sim_time_s - 0.1
        assert second[both[-1]] == first[both[-1]]
    finally:
        other.close()


def test_commands_take_effect_after_the_control_latency(lockstep_sim):
    sim = lockstep_sim
    state = sim.bus.subscriber("joints/state")
    sim.step(40)
    hold_effort = np.array(wait_for(lambda: state.latest, 5.0).effort_nm)
    cmd = msgs.JointCommand(mode=msgs.JointCommand.MODE_POSITION, joint_order_crc32=SPEC.joint_order_crc32)
    target = SPEC.array("default_joint_pos_rad").copy()
    target[12] += 0.4  # arm joint1
    cmd.position_rad.extend(target.tolist())
    sim.bus.publisher("joints/command").publish(cmd)
    time.sleep(0.5)  # simulated time stands still: the command arrives at this step
    received = state.stats.received
    sim.step(3)  # 15 ms < 20 ms latency: still the old targets
    m = wait_for(lambda: state.stats.received >= received + 3 and state.latest, 5.0)
    assert abs(m.effort_nm[12] - hold_effort[12]) < 1.0
    sim.step(2)  # 25 ms: the command acts
    m = wait_for(lambda: state.stats.received >= received + 5 and state.latest, 5.0)
    assert m.effort_nm[12] > hold_effort[12] + 10.0  # kp 100 x 0.4 rad, clipped at 30 N m


def _at(sub, clock: msgs.SimClock):
    """The subscriber's message of the simulated time ``clock`` says (lockstep: it is the last one published)."""
    return wait_for(lambda: (m := sub.latest) is not None and abs(_sim_time_of(m) - clock.sim_time_s) < 1e-9 and m,
                    5.0, what=f"the message of t={clock.sim_time_s}")


def _sim_time_of(m) -> float:
    return m.sim_time_s if isinstance(m, msgs.SimTruth) else (m.header.stamp_ns - _EPOCH[m.header.source]) / 1e9


_EPOCH: dict[str, int] = {}


def test_perturbations_act_and_bad_ones_are_refused(lockstep_sim):
    sim = lockstep_sim
    truth = sim.bus.subscriber("sim/truth")
    state = sim.bus.subscriber("joints/state")
    clock = sim.step(200)  # settle
    before = _at(truth, clock)
    # joints/state carries no sim time: its stamp is the epoch + sim time; learn the epoch from this pair.
    wait_for(lambda: state.latest and state.latest.header.seq == truth.latest.header.seq, 5.0)
    _EPOCH["sim"] = state.latest.header.stamp_ns - round(before.sim_time_s * 1e9)
    weight_n = sum(state.latest.foot_force_n)

    p = msgs.SimPerturbation()
    p.payload.mass_kg = 2.0
    assert sim.perturb(p).applied
    loaded = _at(state, sim.step(400))
    assert sum(loaded.foot_force_n) - weight_n == pytest.approx(2.0 * 9.81, abs=8.0)

    assert sim.perturb(_push(1.0)).applied
    after = _at(truth, sim.step(1))
    assert after.base_twist.linear_mps.x > 0.7  # base frame, the robot faces +x

    p = msgs.SimPerturbation()
    p.teleport.offset_m.y = 0.5
    p.teleport.yaw_rad = 0.3
    assert sim.perturb(p).applied
    moved = _at(truth, sim.step(1))
    assert moved.base_in_world.position_m.y - after.base_in_world.position_m.y == pytest.approx(0.5, abs=0.02)

    p = msgs.SimPerturbation()
    p.friction.sliding = 0.3
    assert sim.perturb(p).applied
    p.friction.sliding = 50.0
    reply = sim.perturb(p)
    assert not reply.applied and "friction" in reply.error
    reply = sim.perturb(msgs.SimPerturbation())
    assert not reply.applied and "names no perturbation" in reply.error
    with pytest.raises(QueryError, match="steps must be"):
        sim.step(10**6)


def test_warp_backend_serves_several_robots(tmp_path):
    # MuJoCo Warp on the CPU (slow, ~15-20 ms a step, but the same code as on a GPU): two robots, one world each.
    # settle_s 0: 15 s of standing at ~15-20 ms a step would take minutes here.
    sim = Sim(tmp_path, "{backend: warp, device: cpu, robots: [w0, w1], lockstep: true, camera_rate_hz: 0, "
                        "settle_s: 0}", robot="w0")
    try:
        sim.wait_ready(robot="w0")
        truths = {r: sim.bus.subscriber("sim/truth", robot=r) for r in ("w0", "w1")}
        states = {r: sim.bus.subscriber("joints/state", robot=r) for r in ("w0", "w1")}
        time.sleep(0.3)
        sim.step(20, robot="w1")  # stepping through either robot's key steps the whole simulator
        for r in ("w0", "w1"):
            m = wait_for(lambda r=r: states[r].latest, 10.0, what=f"joints/state of {r}")
            assert len(m.position_rad) == 18 and m.joint_order_crc32 == SPEC.joint_order_crc32
        assert sim.perturb(_push(1.0), robot="w1").applied
        clock = sim.step(1, robot="w0")
        t0, t1 = (wait_for(lambda r=r: (m := truths[r].latest) and abs(m.sim_time_s - clock.sim_time_s) < 1e-6 and m,
                           5.0, what=f"sim/truth of {r}") for r in ("w0", "w1"))
        # Only w1 was pushed (both are still settling from the drop onto their feet, alike).
        assert t1.base_twist.linear_mps.x - t0.base_twist.linear_mps.x > 0.7
    finally:
        print(sim.close())


def test_cli_steps_and_perturbs_a_lockstep_simulator(lockstep_sim):
    from helpers import umi_cli

    port = lockstep_sim.port
    out = umi_cli("sim", "step", "10", "--connect", f"tcp/127.0.0.1:{port}", "--robot", "lock")
    assert out.returncode == 0, out.stderr
    assert "step" in out.stdout
    out = umi_cli("sim", "push", "--vx", "0.3", "--connect", f"tcp/127.0.0.1:{port}", "--robot", "lock")
    assert out.returncode == 0 and "push applied" in out.stdout, out.stderr
    out = umi_cli("sim", "friction", "99", "--connect", f"tcp/127.0.0.1:{port}", "--robot", "lock")
    assert out.returncode != 0 and "outside" in out.stderr


def test_sim_check_json_has_the_keys_of_the_issue():
    from helpers import umi_cli

    out = umi_cli("sim", "check", "--json", "--backend", "mujoco", "--seconds", "2", timeout_s=120)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout.strip().splitlines()[-1])["mujoco"]
    for key in ("total_mass_kg", "n_joints", "stand_height_drift_m", "non_foot_contacts"):
        assert key in r
    assert r["n_joints"] == 18 and r["non_foot_contacts"] == []


def test_bench_sim_reports_the_service_rate_and_warp_steps_batched_and_one_by_one():
    from helpers import umi_cli

    out = umi_cli("bench", "sim", "--json", "--seconds", "0.5", "--warp-worlds", "1", "--device", "cpu",
                  timeout_s=300)
    assert out.returncode == 0, out.stderr[-2000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["cpu_realtime_factor_camera_off"] > r["cpu_realtime_factor_camera_on"] > 0
    assert r["warp_device"] == "cpu" and r["warp_1_worlds_steps_per_s"] > 0
    # One step per call (as the service steps) replays the same graph: not the ~50x of launching each kernel
    # from Python (docs/sim.md); a generous bound for a loaded machine.
    assert r["warp_1_worlds_one_by_one_step_ms"] < 10 * r["warp_1_worlds_step_ms"]


def test_the_camera_renders_below_the_physics_priority():
    # The wrist camera's render thread (and Mesa's threads it starts) yield to the simulation loop: a slow frame
    # lowers the camera rate, not the physics' (docs/wbc_service.md measures the control path with and without).
    # In a process of its own: MuJoCo picks its GL backend at import, and this test process may have imported it
    # without EGL.
    import os
    import subprocess
    import sys

    code = """
import json, os, time
from umi_sim.camera import CAMERA_NICE, WristCamera
from umi_sim.model import RobotModel
model, frames = RobotModel(), []
cam = WristCamera(model, 64, 48, 80, publish=lambda _i, img: frames.append(img))
cam.submit(0, model.mj.qpos0, 1)
t = time.monotonic()
while not frames and time.monotonic() - t < 10.0:
    time.sleep(0.01)
print(json.dumps({"process": os.getpriority(os.PRIO_PROCESS, 0), "camera": os.getpriority(os.PRIO_PROCESS,
      cam._thread.native_id), "step": CAMERA_NICE, "frames": len(frames)}))
cam.close()
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                         env={**os.environ, "MUJOCO_GL": "egl"})
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["camera"] == min(19, r["process"] + r["step"]) and r["frames"] >= 1, r
