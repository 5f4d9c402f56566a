"""One controller step on the robot: joint state + base pose + targets -> the shared observation -> joint targets.

The observation is built by umi_wbc.obs.build_actor_obs, the function the training environment calls, from the
same quantities: joint positions and velocities, the IMU gyro (base angular velocity in the base frame), the base
orientation in the task frame (odometry), the TCP pose in the task frame (odometry x forward kinematics of the
measured joints: the pose latency is the odometry's own) and the preview targets. Targets are joint positions
q* = default + action_scale * action, clipped to the joint ranges; anything non-finite raises instead of leaving.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import torch

from umi_robots import RobotSpec
from umi_sim.model import RobotModel
from umi_wbc.controller import Controller
from umi_wbc.obs import build_actor_obs


class NonFiniteAction(RuntimeError):
    """The controller produced a non-finite action: the step's command must not be sent."""


@dataclass
class StepInput:
    q_rad: np.ndarray  # (n,)
    dq_radps: np.ndarray  # (n,)
    gyro_radps: np.ndarray  # (3,) base frame
    base_in_task: np.ndarray  # (4, 4)
    targets_in_task: np.ndarray  # (N, 4, 4) at the controller's target times from now
    tcp_in_task: np.ndarray | None = None  # (4, 4) if the caller already has it (else forward kinematics here)


def se3_np(rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations and (..., 3) positions -> (..., 4, 4) transforms."""
    rot, pos = np.asarray(rot), np.asarray(pos)
    t = np.zeros((*rot.shape[:-2], 4, 4))
    t[..., :3, :3] = rot
    t[..., :3, 3] = pos
    t[..., 3, 3] = 1.0
    return t


def mat_to_quat_np(rot: np.ndarray) -> np.ndarray:
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(rot, dtype=np.float64).reshape(9))
    return q


class _ObsPolicy(torch.nn.Module):
    """The shared observation builder followed by the controller, as one module: traced once, a control step is
    one TorchScript call instead of some forty eager torch calls on batch-one tensors."""

    def __init__(self, layout, policy, default_q: torch.Tensor):
        super().__init__()
        self.layout = layout
        self.policy = policy
        self.register_buffer("default_q", default_q)

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return self.policy(build_actor_obs(self.layout, *inputs, self.default_q))


def _trace(module: _ObsPolicy, layout) -> torch.jit.ScriptModule:
    n, k = len(layout.joint_names), len(layout.target_times_s)
    eye = torch.eye(4).unsqueeze(0)
    example = (torch.zeros(1, n), torch.zeros(1, n), torch.tensor([[1.0, 0.0, 0.0, 0.0]]), torch.zeros(1, 3), eye,
               eye, eye.unsqueeze(1).repeat(1, k, 1, 1), torch.zeros(1, n))
    with torch.inference_mode():
        return torch.jit.freeze(torch.jit.trace(module.eval(), example, check_trace=False))


class WbcRuntime:
    def __init__(self, controller: Controller, spec: RobotSpec, model: RobotModel | None = None):
        self.ctrl = controller
        self.spec = spec
        self.layout = controller.layout
        self.model = model or RobotModel(spec, scene=False)
        self._kin = mujoco.MjData(self.model.mj)
        self._tcp = self.model.tcp_site_id
        self.default_q = np.asarray(spec.default_joint_pos_rad, dtype=np.float64)
        rng = np.asarray(spec.joint_range_rad, dtype=np.float64)
        self.q_lo, self.q_hi = rng[:, 0], rng[:, 1]
        self._default_t = torch.tensor(self.default_q, dtype=torch.float32)
        self.last_action = np.zeros(spec.n_joints)
        torch.set_num_threads(1)  # one core: a 132 -> 18 MLP gains nothing from threads and loses to their wake-ups
        self._graph = _trace(_ObsPolicy(self.layout, controller.policy, self._default_t), self.layout) \
            if controller.policy is not None else None

    def tcp_in_base(self, q_rad: np.ndarray) -> np.ndarray:
        """Forward kinematics of the measured joints with the base at the origin."""
        d = self._kin
        d.qpos[:3] = 0.0
        d.qpos[3:7] = (1.0, 0.0, 0.0, 0.0)
        d.qpos[7:] = q_rad
        mujoco.mj_kinematics(self.model.mj, d)
        return se3_np(d.site_xmat[self._tcp].reshape(3, 3), d.site_xpos[self._tcp])

    def tcp_in_task(self, q_rad: np.ndarray, base_in_task: np.ndarray) -> np.ndarray:
        return base_in_task @ self.tcp_in_base(q_rad)

    def reset(self) -> None:
        """Forget the last action (the policy starts from the default pose, as every training episode did)."""
        self.last_action[:] = 0.0

    def _inputs(self, x: StepInput) -> tuple[torch.Tensor, ...]:
        """build_actor_obs's per-step arguments (batch of one), after the layout and before the default pose."""
        f = torch.float32
        return (
            torch.as_tensor(x.q_rad, dtype=f).unsqueeze(0),
            torch.as_tensor(x.dq_radps, dtype=f).unsqueeze(0),
            torch.as_tensor(mat_to_quat_np(x.base_in_task[:3, :3]), dtype=f).unsqueeze(0),
            torch.as_tensor(x.gyro_radps, dtype=f).unsqueeze(0),
            torch.as_tensor(x.tcp_in_task if x.tcp_in_task is not None else self.tcp_in_task(x.q_rad, x.base_in_task),
                            dtype=f).unsqueeze(0),
            torch.as_tensor(x.base_in_task, dtype=f).unsqueeze(0),
            torch.as_tensor(x.targets_in_task, dtype=f).unsqueeze(0),
            torch.as_tensor(self.last_action, dtype=f).unsqueeze(0),
        )

    def observation(self, x: StepInput) -> torch.Tensor:
        return build_actor_obs(self.layout, *self._inputs(x), self._default_t)

    def step(self, x: StepInput) -> np.ndarray:
        """Joint position targets (n,), within the joint ranges; raises NonFiniteAction instead of bad output."""
        with torch.inference_mode():
            action = self._graph(*self._inputs(x))[0].numpy().astype(np.float64)
        if not np.isfinite(action).all():
            raise NonFiniteAction("the controller returned a non-finite action")
        self.last_action = action
        return np.clip(self.default_q + self.spec.action_scale * action, self.q_lo, self.q_hi)
