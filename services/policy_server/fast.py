"""Faster sampling on a GPU: the whole DDIM loop (encoder, every U-Net call, every scheduler step, the
unnormalisation) captured once into a CUDA graph, optionally under bf16 autocast.

Eagerly the loop is launch-bound (facts: 87 ms eager vs 27 ms graphed, fp32, H100, UMI's size). A graph
replays the recorded kernels with no Python in between. It needs fixed shapes and fixed timesteps: the batch,
the observation shapes and the number of DDIM steps are those of the example it was built with. The inputs
(observations, the initial noise) are copied into static buffers before each replay; the output is copied
out. The DDIM timesteps are constants of the graph: the scheduler's per-step coefficients are computed on the
host while capturing, the model's timestep tensors live on the device beforehand (no host-to-device copy may
happen during a capture).
"""

from __future__ import annotations

import torch

from umi_policy.diffusion import DiffusionPolicy


class Sampler:
    """``sampler(obs, generator) -> actions`` as DiffusionPolicy.predict_action, eager (any device) or as a
    CUDA graph (``graph=True``, CUDA only). ``bf16``: the encoder and U-Net under bf16 autocast."""

    def __init__(self, policy: DiffusionPolicy, example_obs: dict[str, torch.Tensor], *, graph: bool = False,
                 bf16: bool = False):
        self.policy = policy.eval()
        self.device = next(policy.parameters()).device
        if graph and self.device.type != "cuda":
            raise ValueError("a CUDA graph needs the policy on a CUDA device")
        self.graph, self.bf16 = graph, bf16
        self._steps = policy.timesteps(self.device)  # on the device before any capture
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
