"""One controller step on the robot: joint state + base pose + targets -> the shared observation -> joint targets.

The observation is built by umi_wbc.obs.build_actor_obs, the function the training environment calls, from the
same quantities: joint positions and velocities, the IMU gyro (base angular velocity in the base frame), the base
orientation in the task frame (odometry), the TCP pose in the task frame (odometry x forward kinematics of the
measured joints: the pose latency is the odometry's own) and the preview targets. Targets are joint positions
q* = default + action_scale * action, clipped to the joint ranges; anything non-finite raises instead of leaving.

Two ways to run builder + network as one call, both made at start from the same two pieces (the builder traced,
the controller's TorchScript): ONNX Runtime (``backend="onnx"``, the default when onnxruntime is installed: one
graph, one thread, a tenth of TorchScript's interpreter overhead on batch-one tensors) and TorchScript
(``backend="torchscript"``). `umi bench wbc` times both side by side; a test holds them equal.
"""

from __future__ import annotations

import io
import warnings
from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np
import torch

from umi_robots import RobotSpec
from umi_sim.model import RobotModel
from umi_traj.rotations import quat_to_matrix_entries, se3_np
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


def se3_from_pose(w: float, x: float, y: float, z: float, px: float, py: float, pz: float) -> np.ndarray:
    """The 4x4 transform of one pose (quaternion normalised), in scalar arithmetic: on the control path, where
    the batched numpy form costs ten times as much for a single pose."""
    r = quat_to_matrix_entries(w, x, y, z)
    return np.array(((r[0], r[1], r[2], px), (r[3], r[4], r[5], py), (r[6], r[7], r[8], pz), (0.0, 0.0, 0.0, 1.0)))


def mat_to_quat_np(rot: np.ndarray) -> np.ndarray:
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(rot, dtype=np.float64).reshape(9))
    return q


class _Obs(torch.nn.Module):
    """The shared observation builder as a module (batch-one inputs in INPUT_NAMES order -> observation)."""

    def __init__(self, layout, default_q: torch.Tensor):
        super().__init__()
        self.layout = layout
        self.register_buffer("default_q", default_q)

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return build_actor_obs(self.layout, *inputs, self.default_q)


class _ObsPolicy(torch.nn.Module):
    """The builder followed by the controller, as one module: traced once, a control step is one TorchScript
    call instead of some forty eager torch calls on batch-one tensors."""

    def __init__(self, layout, policy, default_q: torch.Tensor):
        super().__init__()
        self.obs = _Obs(layout, default_q)
        self.policy = policy

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return self.policy(self.obs(*inputs))


INPUT_NAMES = ("q", "dq", "base_quat", "gyro", "tcp", "base", "targets", "last_action")  # _inputs' order


def _example(layout) -> tuple[torch.Tensor, ...]:
    n, k = len(layout.joint_names), len(layout.target_times_s)
    eye = torch.eye(4).unsqueeze(0)
    return (torch.zeros(1, n), torch.zeros(1, n), torch.tensor([[1.0, 0.0, 0.0, 0.0]]), torch.zeros(1, 3), eye,
            eye, eye.unsqueeze(1).repeat(1, k, 1, 1), torch.zeros(1, n))


def _trace(module: _ObsPolicy, layout) -> torch.jit.ScriptModule:
    with torch.inference_mode():
        return torch.jit.freeze(torch.jit.trace(module.eval(), _example(layout), check_trace=False))


def _onnx_session(layout, policy: torch.jit.ScriptModule, default_q: torch.Tensor):
    """Builder (traced) and network (its TorchScript) exported to ONNX and joined into one graph; an ONNX Runtime
    session on one thread. Returns (session, the input names it kept: unused inputs are pruned by the export)."""
    import onnx
    import onnxruntime as ort
    from onnx import compose

    def export(module, example, inputs, outputs) -> onnx.ModelProto:
        buf = io.BytesIO()
        torch.onnx.export(module, example, buf, dynamo=False, input_names=list(inputs), output_names=list(outputs),
                          opset_version=18)
        return onnx.load_from_string(buf.getvalue())

    obs = export(_Obs(layout, default_q).eval(), _example(layout), INPUT_NAMES, ["obs"])
    with warnings.catch_warnings():
        # A ScriptModule has no Python signature for the exporter to match inputs to; it takes them in order,
        # which is what we give. Without this, every WBC start printed that UserWarning.
        warnings.filterwarnings("ignore", message="no signature found", category=UserWarning)
        net = export(policy, (torch.zeros(1, layout.dim),), ["policy_obs"], ["action"])
    net.ir_version = obs.ir_version = min(obs.ir_version, net.ir_version)
    graph = compose.merge_models(obs, net, io_map=[("obs", "policy_obs")])
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    sess = ort.InferenceSession(graph.SerializeToString(), opts, providers=["CPUExecutionProvider"])
    return sess, [i.name for i in sess.get_inputs()]


def onnxruntime_available() -> bool:
    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        return False
    return True


class WbcRuntime:
    def __init__(self, controller: Controller, spec: RobotSpec, model: RobotModel | None = None,
                 backend: Literal["onnx", "torchscript", "auto"] = "auto"):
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
        if backend == "auto":
            backend = "onnx" if onnxruntime_available() else "torchscript"
        self.backend = backend if controller.policy is not None else "none"  # none: observations only
        if self.backend == "onnx":
            self._sess, self._onnx_inputs = _onnx_session(self.layout, controller.policy, self._default_t)
            self._bind_buffers()
        elif self.backend == "torchscript":
            self._graph = _trace(_ObsPolicy(self.layout, controller.policy, self._default_t), self.layout)

    def tcp_in_base(self, q_rad: np.ndarray) -> np.ndarray:
        """Forward kinematics of the measured joints with the base at the origin."""
        d = self._kin
        d.qpos[:3] = 0.0
        d.qpos[3:7] = (1.0, 0.0, 0.0, 0.0)
        d.qpos[7:] = q_rad
        mujoco.mj_kinematics(self.model.mj, d)
        return se3_np(d.site_xmat[self._tcp].reshape(3, 3), d.site_xpos[self._tcp])

    def warm_up(self, q_rad: np.ndarray) -> None:
        """The step's kinematics and network once more on the last inputs, results unused (the network's bound
        buffers still hold the last step's values; its output is copied out in step(), so redoing it changes
        nothing): what the next step will run is then in this core's caches (WbcService.prepare_step)."""
        self.tcp_in_base(q_rad)
        if self.backend == "onnx":
            self._sess.run_with_iobinding(self._binding)

    def tcp_in_task(self, q_rad: np.ndarray, base_in_task: np.ndarray) -> np.ndarray:
        return base_in_task @ self.tcp_in_base(q_rad)

    def reset(self) -> None:
        """Forget the last action (the policy starts from the default pose, as every training episode did)."""
        self.last_action[:] = 0.0

    def _bind_buffers(self) -> None:
        """Inputs and output live in arrays bound to the session once (by address): a step copies into them and
        runs, with no per-call conversion of Python objects into ONNX Runtime values."""
        example = dict(zip(INPUT_NAMES, (t.numpy() for t in _example(self.layout)), strict=True))
        self._in = {k: np.zeros(example[k].shape, np.float32) for k in self._onnx_inputs}
        self._out = np.zeros((1, self.spec.n_joints), np.float32)
        b = self._binding = self._sess.io_binding()
        for k, a in self._in.items():
            b.bind_input(k, "cpu", 0, np.float32, list(a.shape), a.ctypes.data)
        b.bind_output(self._sess.get_outputs()[0].name, "cpu", 0, np.float32, list(self._out.shape),
                      self._out.ctypes.data)

    def _values(self, x: StepInput) -> dict[str, np.ndarray]:
        """build_actor_obs's per-step arguments (one robot, no batch axis), by INPUT_NAMES."""
        tcp = x.tcp_in_task if x.tcp_in_task is not None else self.tcp_in_task(x.q_rad, x.base_in_task)
        return {"q": x.q_rad, "dq": x.dq_radps, "base_quat": mat_to_quat_np(x.base_in_task[:3, :3]),
                "gyro": x.gyro_radps, "tcp": tcp, "base": x.base_in_task, "targets": x.targets_in_task,
                "last_action": self.last_action}

    def _inputs(self, x: StepInput) -> tuple[torch.Tensor, ...]:
        """The same as float32 tensors with a batch axis of one, in INPUT_NAMES order."""
        v = self._values(x)
        return tuple(torch.as_tensor(np.asarray(v[k], np.float32)).unsqueeze(0) for k in INPUT_NAMES)

    def observation(self, x: StepInput) -> torch.Tensor:
        return build_actor_obs(self.layout, *self._inputs(x), self._default_t)

    def step(self, x: StepInput) -> np.ndarray:
        """Joint position targets (n,), within the joint ranges; raises NonFiniteAction instead of bad output."""
        if self.backend == "onnx":
            for k, v in self._values(x).items():
                if k in self._in:
                    self._in[k][0] = v  # cast to float32 in place
            self._sess.run_with_iobinding(self._binding)
            action = self._out[0].astype(np.float64)
        else:
            with torch.inference_mode():
                action = self._graph(*self._inputs(x))[0].numpy().astype(np.float64)
        if not np.isfinite(action).all():
            raise NonFiniteAction("the controller returned a non-finite action")
        self.last_action = action
        return np.clip(self.default_q + self.spec.action_scale * action, self.q_lo, self.q_hi)
