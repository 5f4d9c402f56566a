"""Backend parity: MuJoCo (CPU, float64) and MuJoCo Warp (float32, here on the CPU with a few worlds) given the same
initial state and the same 2 s of joint commands must agree.

The bound: both integrate the same model with the same solver settings; what differs is float32 vs float64
arithmetic and the order of floating-point operations. Standing still they agree to ~1e-6 rad; with the robot
moving, rounding differences grow through the contacts (a foot lifting off a step earlier): measured here at
8e-4 rad per joint and 2e-4 m for base and TCP (printed by ``test_backends_agree_over_two_seconds`` with -s).
We bound at 5 mrad per joint and 5 mm / 10 mrad for the base and TCP: several times what float32 causes, and
far below what a real modelling difference causes: the same run on the CPU backend with 20 % stiffer gains
differs by 0.17 rad per joint and 3.9 cm at the base within the 2 s.
"""

from __future__ import annotations

import numpy as np
import pytest

from umi_sim.backend import make_backend
from umi_sim.model import RobotModel
from umi_sim.pd import PdTargets

SECONDS, CONTROL_DT_S, N_WORLDS = 2.0, 0.02, 3
JOINT_BOUND_RAD, POS_BOUND_M, QUAT_BOUND = 5e-3, 5e-3, 1e-2


def command_sequence(spec):
    """50 Hz position targets: the legs sway (the trunk rocks) and the arm moves, as a WBC would command."""
    q0 = spec.array("default_joint_pos_rad")
    amp = np.array([0.05, 0.15, 0.2] * 4 + [0.4, 0.3, 0.3, 0.4, 0.4, 0.5])
    for k in range(round(SECONDS / CONTROL_DT_S)):
        t = k * CONTROL_DT_S
        yield PdTargets(q0 + amp * np.sin(2 * np.pi * 1.0 * t + np.arange(18)), np.zeros(18),
                        spec.array("kp").copy(), spec.array("kd").copy())


def run(backend_name: str, n_worlds: int) -> list[list]:
    model = RobotModel()
    sim = make_backend(backend_name, model, n_robots=n_worlds, device="cpu" if backend_name == "warp" else None)
    steps = round(CONTROL_DT_S / sim.dt_s)
    trace = []
    for targets in command_sequence(model.spec):
        for w in range(n_worlds):
            sim.set_targets(w, targets)
        sim.step(steps)
        trace.append([sim.state(w) for w in range(n_worlds)])
    return trace


@pytest.fixture(scope="module")
def traces():
    return run("mujoco", 1), run("warp", N_WORLDS)


def _quat_dist(a, b):
    return min(np.abs(a - b).max(), np.abs(a + b).max())


def test_backends_agree_over_two_seconds(traces):
    cpu, warp = traces
    dq = max(np.abs(c[0].q_rad - w[0].q_rad).max() for c, w in zip(cpu, warp, strict=True))
    dbase = max(np.linalg.norm(c[0].base_pos_m - w[0].base_pos_m) for c, w in zip(cpu, warp, strict=True))
    dquat = max(_quat_dist(c[0].base_quat_wxyz, w[0].base_quat_wxyz) for c, w in zip(cpu, warp, strict=True))
    dtcp = max(np.linalg.norm(c[0].tcp_pos_m - w[0].tcp_pos_m) for c, w in zip(cpu, warp, strict=True))
    measured = f"max joint {dq:.2e} rad, base {dbase:.2e} m, base quat {dquat:.2e}, tcp {dtcp:.2e} m"
    assert dq < JOINT_BOUND_RAD, measured
    assert dbase < POS_BOUND_M and dtcp < POS_BOUND_M, measured
    assert dquat < QUAT_BOUND, measured
    # The robot really moved: a parity test of a robot standing still would prove little.
    travel = max(np.abs(c[0].q_rad - cpu[0][0].q_rad).max() for c in cpu)
    assert travel > 0.3
    print(measured)


def test_worlds_are_independent_and_identical_under_the_same_commands(traces):
    _, warp = traces
    last = warp[-1]
    for w in range(1, N_WORLDS):
        assert np.abs(last[w].q_rad - last[0].q_rad).max() < 1e-5


def test_sensors_and_contacts_agree(traces):
    cpu, warp = traces
    pairs = [(c[0], w[0]) for c, w in zip(cpu[5:], warp[5:], strict=True)]  # after 0.1 s of settling
    # A foot at the point of lifting off may touch in one backend and not in the other for a step: flags must
    # agree almost always, forces closely in the median.
    flags_agree = np.mean([(c.foot_contact == w.foot_contact).all() for c, w in pairs])
    assert flags_agree > 0.9, flags_agree
    assert np.median([np.abs(c.foot_force_n - w.foot_force_n).max() for c, w in pairs]) < 1.0
    assert all(c.non_foot_contacts == w.non_foot_contacts for c, w in pairs)
    assert max(np.abs(c.imu_gyro_radps - w.imu_gyro_radps).max() for c, w in pairs) < 0.05
    assert max(np.abs(c.imu_acc_mps2 - w.imu_acc_mps2).max() for c, w in pairs) < 1.0


def test_warp_steps_are_counted_as_run_through_its_graph():
    """The Warp backend runs each step as a captured graph (on the CPU too): capturing executes nothing,
    so every step asked for must still run once, the first call's included (simulated time tells)."""
    sim = make_backend("warp", RobotModel(), n_robots=2, device="cpu")
    for n_steps, total in ((0, 0), (10, 10), (3, 13), (8, 21)):
        sim.step(n_steps)
        assert sim.step_count == total
        np.testing.assert_allclose(sim.host_arrays()["time"], total * sim.dt_s, rtol=1e-5)
