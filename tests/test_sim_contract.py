"""The simulator passes the robot-interface contract (tests/robot_interface_contract.py), as its own process."""

from __future__ import annotations

import subprocess
import sys

import pytest
from helpers import REPO_ROOT, child_env, free_port, terminate, wait_for
from robot_interface_contract import RobotInterface, RobotInterfaceContract

from umi_core.bus import Bus, zenoh_config
from umi_robots import load_spec

COMPOSE = """
name: contract
robot: {robot}
network:
  hosts:
    local: {{mode: peer, listen: ["tcp/127.0.0.1:{port}"]}}
services:
  sim:
    host: local
    run: umi_sim.service:SimService
    params: {{backend: mujoco, camera_rate_hz: 10, command_timeout_s: 0.25}}
"""


@pytest.fixture(scope="class")
def iface(tmp_path_factory):
    port, robot = free_port(), "contract"
    path = tmp_path_factory.mktemp("sim") / "sim.yaml"
    path.write_text(COMPOSE.format(robot=robot, port=port))
    proc = subprocess.Popen([sys.executable, "-m", "umi_core.run", str(path), "sim"], cwd=REPO_ROOT,
                            env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    bus = Bus(zenoh_config(mode="peer", connect=[f"tcp/127.0.0.1:{port}"]), robot=robot, source="contract")
    iface = RobotInterface(bus=bus, spec=load_spec(), service="sim", camera_rate_hz=10.0, command_timeout_s=0.25)
    bus.subscriber("svc/status", callback=iface.statuses.append, name="sim")
    try:
        state = bus.subscriber("joints/state")
        wait_for(lambda: state.latest, 60.0, what="the simulator's first joints/state")
        wait_for(lambda: iface.statuses, 10.0, what="the simulator's status")
        state.close()
        yield iface
    finally:
        bus.close()
        print(terminate(proc))


class TestSimulatorContract(RobotInterfaceContract):
    pass
