"""WBC training on several GPUs of one host: one process per GPU, rsl-rl's data-parallel PPO.

    umi wbc train --gpus 4 -t toss.npz -o runs/ours --envs 16384
    # the same, by hand:  torchrun --standalone --nproc-per-node 4 -m umi_core.cli wbc train -t ... --envs 16384

`--gpus N` starts N ranks with torchrun's launcher (torch.distributed.run), each running the same
`umi wbc train` with torchrun's environment (WORLD_SIZE, RANK, LOCAL_RANK, MASTER_ADDR/PORT). A rank:
- runs on its own GPU, cuda:LOCAL_RANK (NCCL), or on the CPU with the gloo backend (`--device cpu`: what CI can
  test), with its own seed (seed + rank) and its share of the environments (`--envs` is the total, split evenly;
  IsaacLab's --num_envs, by contrast, is per GPU);
- averages PPO's gradients and the observation normaliser's statistics with the others (rsl-rl does both when
  torch.distributed is initialised), and agrees with them on the sigma curriculum after every iteration (the
  mean of the error EMAs, the highest level), so that every rank trains on one reward;
- leaves logs, checkpoints and the exported controller to rank 0; a wall-clock budget is rank 0's clock.
At the end the ranks compare their weights (a hash each, in train_result.json): a mismatch is an error.
NVLink multicast stays off (NCCL_NVLS_ENABLE=0) unless the caller set it.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class Rank:
    world_size: int = 1
    rank: int = 0
    local_rank: int = 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def current() -> Rank:
    """This process's place in a torchrun launch (world size 1 outside one)."""
    return Rank(int(os.environ.get("WORLD_SIZE", "1")), int(os.environ.get("RANK", "0")),
                int(os.environ.get("LOCAL_RANK", "0")))


def rank_device(device: str, rank: Rank) -> str:
    """The device of this rank: cuda:LOCAL_RANK for a CUDA run (whatever index was given), else the CPU."""
    if not rank.distributed:
        return device
    return f"cuda:{rank.local_rank}" if device.startswith("cuda") else "cpu"


def init(device: str, rank: Rank) -> None:
    """The process group, once per process: NCCL between GPUs, gloo on the CPU."""
    if not rank.distributed or torch.distributed.is_initialized():
        return
    if device.startswith("cuda"):
        torch.cuda.set_device(rank.local_rank)
        torch.distributed.init_process_group("nccl", rank=rank.rank, world_size=rank.world_size,
                                             device_id=torch.device(device))
    else:
        torch.distributed.init_process_group("gloo", rank=rank.rank, world_size=rank.world_size)


def envs_per_rank(total: int, rank: Rank) -> int:
    if total % rank.world_size:
        raise ValueError(f"--envs {total} does not split evenly over {rank.world_size} ranks: give a multiple "
                         f"of {rank.world_size}")
    return total // rank.world_size


def rank0_decides(flag: bool, device: str, rank: Rank) -> bool:
    """Rank 0's flag on every rank (e.g. "the time budget is spent"), so that all ranks stop at one iteration."""
    if not rank.distributed:
        return flag
    t = torch.tensor([int(flag)], device=device)
    torch.distributed.broadcast(t, src=0)
    return bool(t.item())


def agree_curriculum(env, rank: Rank) -> None:
    """One curriculum for all ranks: the mean of their error EMAs and the highest of their levels."""
    if not rank.distributed:
        return
    ema, level = (t.clone() for t in env.curriculum_tensors())
    torch.distributed.all_reduce(ema)
    torch.distributed.all_reduce(level, op=torch.distributed.ReduceOp.MAX)
    env.set_curriculum_tensors(ema / rank.world_size, level)


def weights_digest(modules) -> str:
    h = hashlib.sha256()
    for m in modules:
        for name, t in sorted(m.state_dict().items()):
            h.update(name.encode())
            h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def compare_weights(modules, rank: Rank) -> list[str]:
    """Every rank's weights digest (rank order); raises if they differ (the ranks trained apart)."""
    digest = weights_digest(modules)
    if not rank.distributed:
        return [digest]
    digests: list = [None] * rank.world_size
    torch.distributed.all_gather_object(digests, digest)
    if len(set(digests)) != 1:
        raise RuntimeError(f"the ranks' weights differ after training ({digests}): the gradient averaging did "
                           "not hold; this run's checkpoints are rank 0's alone")
    return digests


def finish(rank: Rank) -> None:
    if rank.distributed and torch.distributed.is_initialized():
        torch.distributed.destroy_process_group()


def launch(gpus: int, device: str, rank_argv: list[str]) -> int:
    """Start `gpus` ranks of `umi <rank_argv>` with torchrun's launcher on this host; their exit status."""
    if device.startswith("cuda"):
        have = torch.cuda.device_count()
        if have < gpus:
            raise ValueError(f"--gpus {gpus} asks for more GPUs than this host has ({have}): give at most {have}")
    env = {**os.environ, "NCCL_NVLS_ENABLE": os.environ.get("NCCL_NVLS_ENABLE", "0")}
    env.setdefault("OMP_NUM_THREADS", "1")  # torchrun's own default for its ranks, without its warning
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc-per-node={gpus}",
           "-m", "umi_core.cli", *rank_argv]
    return subprocess.run(cmd, env=env).returncode
