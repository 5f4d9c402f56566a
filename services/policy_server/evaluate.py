"""Open-loop evaluation of a diffusion policy on demonstrations: `umi policy eval`, and training's evaluations.

For each probed sample of a UMI dataset the policy samples a chunk from the recorded observation; its errors
against the demonstrated chunk, over the steps a server executes, are umi_policy.pose_repr.action_errors. This
is UMI's ``train_action_mse_error`` in metres and degrees; it says whether a checkpoint has learnt its data
before it drives a robot (a multimodal task keeps the later steps' errors up; step 0's error goes to 0).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from umi_policy.dataset import UmiDataset
from umi_policy.diffusion import DiffusionPolicy
from umi_policy.pose_repr import action_errors
from umi_traj.replay_buffer import episode_bounds, open_replay_buffer

VAL_FRACTION = 0.1  # training's default validation split


def validation_episodes(n_episodes: int, fraction: float = VAL_FRACTION) -> list[int]:
    """Training's split: the last ``fraction`` of the episodes (at least one, never all) are for validation."""
    n_val = min(n_episodes - 1, max(0, round(fraction * n_episodes))) if fraction else 0
    return list(range(n_episodes - n_val, n_episodes))


def probe_batch(dataset: UmiDataset, samples: int) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    """``samples`` samples spread evenly over the dataset (the same ones each time: comparable evaluations)."""
    pick = np.linspace(0, len(dataset) - 1, min(samples, len(dataset))).round().astype(int)
    return torch.utils.data.default_collate([dataset[int(i)] for i in pick])


@torch.no_grad()
def sampled_errors(policy: DiffusionPolicy, batch: tuple[dict[str, torch.Tensor], torch.Tensor], steps: int,
                   device: str | torch.device = "cpu", seed: int = 1234, chunk: int = 64) -> dict[str, float]:
    """The policy's open-loop errors on ``batch`` over its first ``steps`` action steps (fixed sampling noise),
    sampled ``chunk`` samples at a time."""
    obs, action = batch
    g = torch.Generator(device=device).manual_seed(seed)
    preds = []
    for lo in range(0, len(action), chunk):
        part = {k: v[lo:lo + chunk].to(device) for k, v in obs.items()}
        preds.append(policy.predict_action(part, generator=g).float().cpu().numpy())
    return action_errors(np.concatenate(preds), action.numpy(), steps)


def evaluate_checkpoint(checkpoint: str | Path, dataset: str | Path, *, episodes: str = "val", samples: int = 256,
                        ema: bool = True, device: str = "cpu", seed: int = 1234) -> dict:
    """`umi policy eval`: a checkpoint's open-loop errors on ``episodes`` of ``dataset`` ('val': training's
    validation split, 'all', or 'A-B' / 'A' episode indices)."""
    from umi_policy.tasks import TASKS
    from umi_policy.umi_ckpt import load_policy, read_checkpoint

    ckpt = read_checkpoint(checkpoint)
    policy = load_policy(ckpt, ema=ema, device=device).eval()
    pc = policy.cfg
    with open_replay_buffer(dataset) as root:
        n_episodes = len(episode_bounds(root, dataset))
    chosen = _episodes(episodes, n_episodes, (ckpt.cfg.get("training") or {}).get("val_episodes"))
    action_meta = ckpt.cfg["shape_meta"]["action"]
    serving = ckpt.cfg.get("serving") or {}
    settings = TASKS.get(ckpt.cfg.get("task_name"))
    steps = int(serving.get("executed_steps") or (settings.executed_steps if settings else pc.horizon))
    ds = UmiDataset(dataset, image_keys=tuple(pc.rgb_keys), image_horizon=pc.n_obs_steps,
                    proprio_horizon=max((h for _, h in pc.low_dim_obs.values()), default=1),
                    output_steps=pc.horizon, down_sample_steps=int(action_meta.get("down_sample_steps", 1)),
                    low_dim_keys=tuple(pc.low_dim_obs), episodes=chosen)
    batch = probe_batch(ds, samples)
    steps = min(steps, pc.horizon)
    errors = sampled_errors(policy, batch, steps, device, seed)
    # The reference: a "policy" that holds the current pose (each chunk the identity, the gripper as it is).
    demonstrated = batch[1].numpy()
    hold = np.broadcast_to(demonstrated[:, :1], demonstrated.shape)
    baseline = action_errors(hold, demonstrated, steps)
    return {"checkpoint": str(checkpoint), "dataset": str(dataset), "episodes": chosen,
            "samples": len(demonstrated), "executed_steps": steps, "weights": "ema" if ema else "model", **errors,
            "hold_pos_err_m": baseline["pos_err_m"], "hold_orn_err_deg": baseline["orn_err_deg"]}


def _episodes(spec: str, n_episodes: int, recorded_val: list[int] | None = None) -> list[int]:
    """``recorded_val``: the validation episodes the checkpoint's training wrote (None for checkpoints without
    them, e.g. UMI's own: training's default split)."""
    if spec == "val":
        if recorded_val is None:
            return validation_episodes(n_episodes) or list(range(n_episodes))
        if any(not 0 <= int(e) < n_episodes for e in recorded_val):
            raise ValueError(f"the checkpoint was validated on episodes {recorded_val[0]}-{recorded_val[-1]}, which "
                             f"this dataset ({n_episodes} episodes) lacks: give --episodes all or a range")
        return [int(e) for e in recorded_val] or list(range(n_episodes))
    if spec == "all":
        return list(range(n_episodes))
    try:
        lo, _, hi = spec.partition("-")
        chosen = list(range(int(lo), int(hi or lo) + 1))
    except ValueError:
        raise ValueError(f"episodes {spec!r}: give 'val', 'all', an index or a range like 30-35") from None
    if not chosen or chosen[0] < 0 or chosen[-1] >= n_episodes:
        raise ValueError(f"episodes {spec!r}: the dataset has episodes 0-{n_episodes - 1}")
    return chosen
