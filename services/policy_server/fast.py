"""Faster sampling on a GPU: the whole DDIM loop (encoder, every U-Net call, every scheduler step, the
unnormalisation) captured once into a CUDA graph, optionally under bf16 autocast.

Eagerly the loop is launch-bound (facts: 87 ms eager vs 27 ms graphed, fp32, H100, UMI's size). Under the
graph what is left is kernel time: cuDNN's layout transposes around each small convolution and many small
normalisation and activation kernels; ``compiled=True`` removes most of both (MatmulConv1d, TorchInductor). A graph
replays the recorded kernels with no Python in between. It needs fixed shapes and fixed timesteps: the batch,
the observation shapes and the number of DDIM steps are those of the example it was built with. The inputs
(observations, the initial noise) are copied into static buffers before each replay; the output is copied
out. The DDIM timesteps are constants of the graph: the scheduler's per-step coefficients are computed on the
host while capturing, the model's timestep tensors live on the device beforehand (no host-to-device copy may
happen during a capture).
"""

from __future__ import annotations

import contextlib
import copy

import torch
from torch import nn

from umi_policy.diffusion import DiffusionPolicy


class MatmulConv1d(nn.Module):
    """A Conv1d as one matrix product over unfolded windows: the same weights and result (to float rounding).
    At batch one and 16-64 steps a U-Net convolution is a skinny GEMM; cuDNN runs it with NCHW <-> NHWC
    transposes around every call (on an H200: 832 transpose kernels in one UMI-size sampling, 9 ms of kernel
    time), which the GEMM does not need."""

    def __init__(self, conv: nn.Conv1d):
        super().__init__()
        o, i, k = conv.weight.shape
        self.k, self.stride, self.pad = k, conv.stride[0], conv.padding[0]
        # (I*K, O): the unfolded window (channel-major, then tap) times this gives the output channels.
        self.weight = nn.Parameter(conv.weight.detach().reshape(o, i * k).t().contiguous(), requires_grad=False)
        self.bias = conv.bias

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.pad:
            x = nn.functional.pad(x, (self.pad, self.pad))
        cols = x.unfold(2, self.k, self.stride)  # (B, I, T, K)
        b, i, t, k = cols.shape
        y = cols.permute(0, 2, 1, 3).reshape(b, t, i * k) @ self.weight  # (B, T, O)
        if self.bias is not None:
            y = y + self.bias
        return y.transpose(1, 2)


def matmul_convs(module: nn.Module) -> nn.Module:
    """Every plain Conv1d in ``module`` (in place) as a MatmulConv1d, for inference."""
    for name, child in module.named_children():
        if type(child) is nn.Conv1d and child.groups == 1 and child.dilation[0] == 1 and child.padding_mode == "zeros":
            setattr(module, name, MatmulConv1d(child))
        else:
            matmul_convs(child)
    return module


def compiled_copy(policy: DiffusionPolicy, *, gemm_convs: bool = True, mode: str | None = None) -> DiffusionPolicy:
    """An inference copy of the policy: the U-Net's convolutions as GEMMs (``gemm_convs``) and the U-Net and the
    encoder compiled by TorchInductor (fused GroupNorm / Mish / FiLM; ``mode``: torch.compile's). Build it
    before a CUDA graph is captured over it."""
    p = copy.deepcopy(policy).eval()
    if gemm_convs:
        matmul_convs(p.model)
    p.model = torch.compile(p.model, dynamic=False, mode=mode)
    p.obs_encoder = torch.compile(p.obs_encoder, dynamic=False, mode=mode)
    return p


@contextlib.contextmanager
def _matmul_precision(precision: str):
    old = torch.get_float32_matmul_precision()
    torch.set_float32_matmul_precision(precision)
    try:
        yield
    finally:
        torch.set_float32_matmul_precision(old)


class Sampler:
    """``sampler(obs, generator) -> actions`` as DiffusionPolicy.predict_action, eager (any device) or as a
    CUDA graph (``graph=True``, CUDA only). ``bf16``: the encoder and U-Net under bf16 autocast. ``compiled``:
    the graph over compiled_copy(policy) (CUDA only; the copy takes about 30 s to compile on first use).
    ``tf32``: fp32 matmuls on TF32 tensor cores while the graph is compiled and captured (the graph keeps the
    kernels chosen then; the process's own setting is restored afterwards). With ``compiled`` the convolutions
    are GEMMs, so TF32 reaches them too: on an H100 13.9 ms against 30.5 ms for the plain graph, actions within
    0.004 (docs/policy.md)."""

    def __init__(self, policy: DiffusionPolicy, example_obs: dict[str, torch.Tensor], *, graph: bool = False,
                 bf16: bool = False, compiled: bool = False, tf32: bool = False):
        if (compiled or tf32) and not graph:
            raise ValueError("compiled=True and tf32=True go with graph=True (they shape the captured CUDA graph)")
        with _matmul_precision("high") if tf32 else contextlib.nullcontext():
            self._build(policy, example_obs, graph, bf16, compiled)

    def _build(self, policy: DiffusionPolicy, example_obs: dict[str, torch.Tensor], graph: bool, bf16: bool,
               compiled: bool) -> None:
        self.policy = compiled_copy(policy) if compiled else policy.eval()
        self.device = next(policy.parameters()).device
        if graph and self.device.type != "cuda":
            raise ValueError("a CUDA graph needs the policy on a CUDA device")
        self.graph, self.bf16 = graph, bf16
        # The copy's own scheduler: compiled_copy deep-copies the policy, and the loop steps the copy's.
        self._steps = self.policy.timesteps(self.device)  # on the device before any capture
        batch = next(iter(example_obs.values())).shape[0]
        self._noise_shape = (batch, policy.cfg.horizon, policy.cfg.action_dim)
        if graph:
            self._obs = {k: v.detach().clone().to(self.device) for k, v in example_obs.items()}
            self._noise = torch.zeros(self._noise_shape, device=self.device)
            side = torch.cuda.Stream()
            side.wait_stream(torch.cuda.current_stream())
            with torch.cuda.stream(side), torch.inference_mode():
                for _ in range(2):  # warm-up outside the capture (cuDNN/cuBLAS choices, lazy inits)
                    self._loop(self._obs, self._noise)
            torch.cuda.current_stream().wait_stream(side)
            self._graph = torch.cuda.CUDAGraph()
            with torch.cuda.graph(self._graph), torch.inference_mode():
                self._out = self._loop(self._obs, self._noise)

    def _loop(self, obs: dict[str, torch.Tensor], noise: torch.Tensor) -> torch.Tensor:
        return self.policy.denoise(obs, noise, self._steps, self.bf16)

    def __call__(self, obs: dict[str, torch.Tensor], generator: torch.Generator | None = None) -> torch.Tensor:
        noise = torch.randn(self._noise_shape, generator=generator, device=self.device)
        if not self.graph:
            with torch.inference_mode():
                return self._loop({k: v.to(self.device) for k, v in obs.items()}, noise)
        for k, v in obs.items():
            self._obs[k].copy_(v)
        self._noise.copy_(noise)
        self._graph.replay()
        return self._out.clone()
