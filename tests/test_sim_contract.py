"""The simulator passes the robot-interface contract (tests/robot_interface_contract.py), as its own process."""

from __future__ import annotations

import pytest
from helpers import wait_for
from robot_interface_contract import RobotInterface, RobotInterfaceContract
from sim_helpers import Sim

from umi_robots import load_spec


@pytest.fixture(scope="class")
def iface(tmp_path_factory):
    sim = Sim(tmp_path_factory.mktemp("sim"), "{backend: mujoco, camera_rate_hz: 10, command_timeout_s: 0.25}",
              robot="contract", source="contract")
    iface = RobotInterface(bus=sim.bus, spec=load_spec(), service="sim", camera_rate_hz=10.0, command_timeout_s=0.25)
    sim.bus.subscriber("svc/status", callback=iface.statuses.append, name="sim")
    try:
        state = sim.bus.subscriber("joints/state")
        wait_for(lambda: state.latest, 60.0, what="the simulator's first joints/state")
        wait_for(lambda: iface.statuses, 10.0, what="the simulator's status")
        state.close()
        yield iface
    finally:
        print(sim.close())


class TestSimulatorContract(RobotInterfaceContract):
    pass
