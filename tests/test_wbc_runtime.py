"""The runtime builds the very observation the training environment builds, from what the robot measures."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from umi_sim.model import RobotModel
from umi_traj.generators import generate
from umi_traj.rotations import quat_to_matrix, se3_np
from umi_wbc.controller import Controller
from umi_wbc.runtime import StepInput, WbcRuntime
from umi_wbc.train.train import make_env


def test_runtime_observation_equals_the_training_observation(tmp_path):
    generate("toss", count=2, seed=0).save(tmp_path / "t.npz")
    # Pose latency 0: the runtime's TCP pose is the odometry's (its latency is the odometry's own).
    env = make_env(tmp_path / "t.npz", "ours", 2, "cpu", seed=3, pose_latency_s=0.0)
    gen = torch.Generator().manual_seed(0)
    for _ in range(5):
        obs, *_ = env.step(torch.randn(2, 18, generator=gen) * 0.3)
    clean = obs["critic"][:, : env.layout.dim]
    rt = WbcRuntime(Controller(policy=None, layout=env.layout, metadata={}), env.spec, RobotModel(env.spec))
    times = env._episode_time_s().unsqueeze(-1) + env.target_times
    targets = env._targets_in_task(times)
    for i in range(2):
        qpos, qvel = env.qpos[i].double().numpy(), env.qvel[i].double().numpy()
        rt.last_action = env.action[i].double().numpy()
        x = StepInput(q_rad=qpos[7:], dq_radps=qvel[6:], gyro_radps=qvel[3:6],
                      base_in_task=se3_np(quat_to_matrix(qpos[3:7]), qpos[:3]),
                      targets_in_task=targets[i].double().numpy())
        np.testing.assert_allclose(rt.observation(x)[0].numpy(), clean[i].numpy(), atol=2e-4)


@pytest.mark.parametrize("backend", ["onnx", "torchscript"])
def test_the_one_call_step_equals_observation_then_policy(backend):
    from umi_robots import load_spec
    from umi_wbc.bench import _same_shape_controller

    spec = load_spec()
    ctrl = _same_shape_controller(spec)
    rt = WbcRuntime(ctrl, spec, backend=backend)
    assert rt.backend == backend
    rng = np.random.default_rng(1)
    base = se3_np(quat_to_matrix(np.array([0.99, 0.05, -0.03, 0.1]) / np.linalg.norm([0.99, 0.05, -0.03, 0.1])),
                  np.array([0.1, -0.2, 0.3]))
    targets = np.stack([se3_np(np.eye(3), np.array([0.5, 0.0, 0.4 + 0.01 * k])) for k in range(8)])
    for _ in range(3):
        x = StepInput(np.asarray(spec.default_joint_pos_rad) + rng.normal(0, 0.05, 18), rng.normal(0, 1, 18),
                      rng.normal(0, 0.2, 3), base, targets)
        last = rt.last_action.copy()
        eager = ctrl.act(rt.observation(x))[0].numpy()
        rt.last_action = last
        q = rt.step(x)
        np.testing.assert_allclose(rt.last_action, eager, atol=1e-5)
        np.testing.assert_allclose(q, np.clip(rt.default_q + 0.25 * eager, rt.q_lo, rt.q_hi), atol=1e-5)
        # The warm-up before the next trigger (WbcService.prepare_step) reruns the last step: it changes nothing
        # the next step reads, so the assertions above hold for that step too.
        action = rt.last_action.copy()
        rt.warm_up(x.q_rad + 0.1)
        assert np.array_equal(rt.last_action, action)


def test_compute_bench_reports_the_issue_keys():
    from umi_wbc.bench import run_wbc_compute_bench

    r = run_wbc_compute_bench(steps=20, core=None)
    assert r["compute_p99_ms"] > 0 and r["step_us"]["p50"] <= r["step_us"]["p99"]
    assert r["steps"] == 20 and set(r["step_us"]) == {"p50", "p99"}


def test_the_scalar_pose_transform_equals_the_batched_one():
    from umi_traj.rotations import quat_to_matrix
    from umi_wbc.runtime import se3_from_pose

    rng = np.random.default_rng(0)
    for _ in range(20):
        q, p = rng.normal(size=4), rng.normal(size=3)  # not normalised: both normalise
        assert np.allclose(se3_from_pose(*q, *p), se3_np(quat_to_matrix(q), p), atol=1e-12)
