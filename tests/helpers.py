"""Shared by the bus tests: free ports, sample messages of every stream, child processes on loopback."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

from umi_core import msgs
from umi_core.launcher import terminate_child

TESTS_DIR = Path(__file__).resolve().parent
REPO_ROOT = TESTS_DIR.parent
# The `umi` console script, without depending on it being installed.
UMI_CLI = [sys.executable, "-c", "from umi_core.cli import main; main()"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def sample_messages() -> dict[str, msgs.Message]:
    """One filled-in message per registry stream (values chosen so every field is non-default)."""
    js = msgs.JointState(joint_order_crc32=0xDEADBEEF, gripper_width_m=0.042)
    js.position_rad.extend([0.1 * i for i in range(18)])
    js.velocity_radps.extend([-0.2 * i for i in range(18)])
    js.effort_nm.extend([1.5 * i for i in range(18)])
    js.imu.orientation.w, js.imu.orientation.z = 0.9, 0.1
    js.imu.angular_velocity_radps.y = 0.3
    js.imu.linear_acceleration_mps2.z = 9.81
    js.foot_contact.extend([True, False, True, True])
    js.foot_force_n.extend([10.0, 0.0, 12.5, 11.0])

    cmd = msgs.JointCommand(mode=msgs.JointCommand.MODE_POSITION, joint_order_crc32=7, gripper_width_m=0.08)
    cmd.position_rad.extend([0.01 * i for i in range(18)])
    cmd.velocity_radps.extend([0.0] * 18)
    cmd.kp.extend([40.0] * 12 + [100.0, 100.0, 100.0, 20.0, 20.0, 5.0])
    cmd.kd.extend([1.0] * 12 + [3.0, 3.0, 3.0, 2.0, 1.0, 0.5])

    pose = msgs.BasePose(source=msgs.BasePose.SOURCE_IPHONE_VIO, estimated_latency_s=0.14, reset_count=2)
    pose.base_in_task.position_m.x = 1.25
    pose.base_in_task.orientation.w = 1.0
    pose.base_twist.angular_radps.z = 0.5

    ee = msgs.EEState(gripper_width_m=0.03)
    ee.tcp_in_task.position_m.z = 0.6
    ee.tcp_in_task.orientation.x = 1.0
    ee.tcp_twist.linear_mps.x = 0.2

    traj = msgs.EETrajectory(policy_id="replay", generation=12)
    for i in range(16):
        wp = traj.waypoints.add(time_ns=1_700_000_000_000_000_000 + i * 100_000_000, gripper_width_m=0.05)
        wp.tcp_in_task.position_m.x = 0.5 + 0.01 * i
        wp.tcp_in_task.orientation.w = 1.0

    img = msgs.CompressedImage(format="jpeg", data=b"\xff\xd8\xff\xe0fakejpeg\xff\xd9", width_px=224, height_px=224,
                               frame_id="wrist_camera")
    img.intrinsics.fx_px, img.intrinsics.fy_px, img.intrinsics.cx_px, img.intrinsics.cy_px = 120.0, 120.0, 112.0, 112.0
    img.intrinsics.distortion_model = "fisheye"
    img.intrinsics.distortion.extend([0.01, -0.002, 0.0, 0.0])

    truth = msgs.SimTruth(sim_time_s=3.5)
    truth.base_in_world.position_m.z = 0.27
    truth.tcp_in_world.position_m.x = 0.4
    truth.foot_contact.extend([True] * 4)
    truth.non_foot_contacts.append("calf_FL")

    clock = msgs.SimClock(sim_time_s=3.5, step=700, lockstep=True, realtime_factor=1.0)

    status = msgs.ServiceStatus(name="wbc", host="robot", pid=1234, state=msgs.ServiceStatus.STATE_RUNNING,
                                uptime_s=12.0, target_rate_hz=50.0, loop_rate_hz=49.9, period_jitter_p50_ms=0.1,
                                period_jitter_p99_ms=0.4, overruns=1, dropped=2, rejected=3, last_event="hold")
    status.inputs.add(key="umi/go2/joints/state", rate_hz=200.0, latency_p50_ms=0.3, latency_p99_ms=0.9,
                      received=100, lost=1, dropped=0)
    status.metrics["realtime_factor"] = 0.99

    info = msgs.PolicyInfo(name="cup", host="desktop", checkpoint_sha256="ab" * 32, task="cup_arrangement",
                           frequency_hz=3.0, obs_horizon=2, output_steps=16, executed_steps=8, action_dt_s=0.1,
                           ready=True)
    return {
        "joints/state": js, "joints/command": cmd, "odom/pose": pose, "ee/state": ee, "ee/trajectory": traj,
        "camera/wrist": img, "sim/truth": truth, "sim/clock": clock, "svc/status": status, "policy/info": info,
    }


def overwritten(payload: bytes, edits: list[tuple[int, int]]) -> bytes:
    """``payload`` with byte ``at % len`` set to ``value`` for each (at, value): a corrupted message."""
    out = bytearray(payload)
    for at, value in edits:
        out[at % len(out)] = value
    return bytes(out)


def stream_params(stream_name: str) -> dict[str, str]:
    """Key parameters the tests use for streams that need more than the robot id."""
    return {"name": "test"} if stream_name in ("svc/status", "policy/info") else {}


def child_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("UMI_")}
    env["PYTHONUNBUFFERED"] = "1"
    env.update(extra)
    return env


def fixtures_pythonpath() -> str:
    """This process's PYTHONPATH (e.g. another tree's umi_core) with tests/ after it: for the services defined in
    tests/ (runtime_fixtures, slow_import_fixture, svc_fixtures)."""
    return os.pathsep.join(p for p in (os.environ.get("PYTHONPATH"), str(TESTS_DIR)) if p)


def fixtures_env(**extra: str) -> dict[str, str]:
    """child_env with tests/ on PYTHONPATH (fixtures_pythonpath)."""
    return child_env(PYTHONPATH=fixtures_pythonpath(), **extra)


def start_peer(*args: str, env: dict[str, str] | None = None) -> subprocess.Popen:
    """Start tests/peer.py in its own process; returns once it printed 'ready'."""
    proc = subprocess.Popen(
        [sys.executable, str(TESTS_DIR / "peer.py"), *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.PIPE, text=True, env=env or child_env(),
    )
    line = proc.stdout.readline().strip()
    if line != "ready":
        proc.kill()
        raise RuntimeError(f"peer {args} did not start: {line!r} {proc.stderr.read()}")
    return proc


def stop(proc: subprocess.Popen, timeout_s: float = 10.0) -> str:
    """Close the child's stdin (its cue to exit) and return its stderr."""
    try:
        _, err = proc.communicate(input="", timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    return err


def terminate(proc: subprocess.Popen, timeout_s: float = 10.0) -> str:
    """SIGTERM a service process (its clean stop), SIGKILL if it does not exit; return what it printed."""
    return terminate_child(proc, timeout_s)


def wait_for(predicate, timeout_s: float, interval_s: float = 0.02, what: str = "condition"):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def umi_cli(*args: str, env: dict[str, str] | None = None, timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([*UMI_CLI, *args],
                          capture_output=True, text=True, env=env or child_env(), timeout=timeout_s)


def accepted_trajectories(wbc_metrics: dict) -> float:
    """Trajectories the WBC took (its status counts all it received and those it rejected)."""
    return wbc_metrics.get("trajectories", 0.0) - wbc_metrics.get("rejected_trajectories", 0.0)


ONE_SERVICE_COMPOSE = """
name: {service}test
robot: {robot}
network:
  hosts:
    local: {{mode: peer, listen: ["tcp/127.0.0.1:{port}"]}}
services:
  {service}:
    host: local
    run: {run}
    restart: "no"
    params: {params}
"""


def start_service(tmp_path: Path, service: str, run: str, robot: str, params: str,
                  env: dict[str, str] | None = None, **popen) -> tuple[subprocess.Popen, int]:
    """``python -m umi_core.run`` of a compose file holding one service (params: a YAML/JSON mapping) that
    listens on a free loopback port; returns the process and the port a test bus connects to."""
    port = free_port()
    path = tmp_path / f"{service}-{port}.yaml"
    path.write_text(ONE_SERVICE_COMPOSE.format(service=service, robot=robot, port=port, run=run, params=params))
    proc = subprocess.Popen([sys.executable, "-m", "umi_core.run", str(path), service], cwd=REPO_ROOT,
                            env=env or child_env(), text=True, **popen)
    return proc, port


def run_service_to_exit(tmp_path: Path, service: str, run: str, robot: str, params: str,
                        timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    """start_service, then wait for it to exit (a configuration error's exit): its output and return code."""
    proc, _ = start_service(tmp_path, service, run, robot, params, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
