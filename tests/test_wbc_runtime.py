"""The runtime builds the very observation the training environment builds, from what the robot measures."""

from __future__ import annotations

import numpy as np
import torch

from umi_sim.model import RobotModel
from umi_traj.generators import generate
from umi_wbc.controller import Controller
from umi_wbc.runtime import StepInput, WbcRuntime, quat_to_mat_np, se3_np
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
                      base_in_task=se3_np(quat_to_mat_np(qpos[3:7]), qpos[:3]),
                      targets_in_task=targets[i].double().numpy())
        np.testing.assert_allclose(rt.observation(x)[0].numpy(), clean[i].numpy(), atol=2e-4)
