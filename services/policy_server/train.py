"""`umi policy train`: the diffusion policy on a UMI dataset.zarr.zip, UMI's recipe (facts/umi-formats.md).

AdamW 3e-4 (the camera encoders at a tenth), batch 64, the denoising loss, an EMA of the weights (power 0.75),
cosine learning-rate decay after a warm-up; horizons and down-sampling from the task's settings (umi_policy.tasks).
Episodes are split into train and validation by episode. Writes ``<out>/latest.ckpt`` (UMI's format: our
checkpoint reader and `umi policy inspect` read it; the server will load it) and ``<out>/metrics.jsonl`` (one row
per logged step: train loss; at each evaluation the validation loss and the open-loop action errors of the EMA
weights, which the server runs, on a fixed batch of validation samples: ``val_pos_err_m``, ``val_orn_err_deg``,
``val_width_err_m`` over the executed steps, and ``val_first_step_pos_err_m``, which goes to 0 as the denoiser
learns (umi_policy.pose_repr.action_errors; ``train_*`` when there is no validation split).
"""

from __future__ import annotations

import copy
import json
import math
import multiprocessing
import time
from pathlib import Path

import torch

from umi_policy.augment import UMI_COLOR_JITTER, UMI_CROP_RATIO
from umi_policy.dataset import LOW_DIM_KEYS, LOW_DIM_SIZES, UmiDataset, fit_normalizer
from umi_policy.diffusion import DiffusionPolicy, PolicyConfig, ema_parameters, make_ema
from umi_policy.evaluate import VAL_FRACTION, probe_batch, sampled_errors, validation_episodes
from umi_policy.tasks import task as task_settings
from umi_policy.umi_ckpt import save_checkpoint, umi_config
from umi_traj.replay_buffer import UMI_FPS, episode_bounds, open_replay_buffer


def _cosine(step: int, total: int, warmup: int) -> float:
    if step < warmup:
        return (step + 1) / warmup
    return 0.5 * (1.0 + math.cos(math.pi * min(1.0, (step - warmup) / max(1, total - warmup))))


def _same_settings(path: Path, prior, meta: dict, what: str) -> None:
    """Refuse a checkpoint whose model or task settings differ from the ones this call trains with."""
    from umi_policy.umi_ckpt import policy_config

    def settings(policy_cfg, task_name) -> dict:  # the encoder's pretrained file may move between chunks
        return {**{k: v for k, v in policy_cfg.__dict__.items() if k != "encoder_weights"}, "task_name": task_name}

    # Both as the checkpoint reader sees them (a low-dim policy's frame count, e.g., is read from its keys).
    ours = settings(policy_config(meta, path), meta["task_name"])
    theirs = settings(prior.policy_cfg, prior.cfg.get("task_name"))
    differ = sorted(k for k in ours if ours[k] != theirs.get(k))
    if differ:
        changes = ", ".join(f"{k}: {theirs.get(k)!r}, now {ours[k]!r}" for k in differ)
        raise ValueError(f"{path} was trained with other settings ({changes}): {what}")


def _resumable(path: Path, meta: dict):
    """The checkpoint a resumed run continues, checked against the configuration this call writes."""
    from umi_policy.umi_ckpt import read_checkpoint

    prior = read_checkpoint(path)  # a CheckpointError (a ValueError) names a missing or unreadable file
    if "step" not in (prior.cfg.get("training") or {}) or prior.optimizer_state is None \
            or "ema_model" not in prior.state_dicts:
        raise ValueError(f"{path} holds no training state (step, optimiser, EMA) to resume: it is a serving copy "
                         "or another trainer's checkpoint; start a new run in another --out")
    _same_settings(path, prior, meta, "resume with the same options, or start a new run in another --out")
    return prior


def _initial_weights(path: Path, meta: dict) -> dict:
    """The weights a new run starts from (a fine-tune): the checkpoint's model weights (what a resumed run would
    continue; a returned serving copy holds its EMA weights under that name), without the normaliser, which is
    fitted to this run's dataset."""
    from umi_policy.umi_ckpt import read_checkpoint

    prior = read_checkpoint(path)
    _same_settings(path, prior, meta, "start from a checkpoint of the same model (encoder, U-Net, horizons, "
                   "image size, task)")
    return {k: v for k, v in prior.state_dicts["model"].items() if not k.startswith("normalizer.")}


def loader_context() -> multiprocessing.context.BaseContext:
    """Data-loader workers are forks of a fork server that has imported the dataset's modules (torch among them)
    once, so a worker starts in about what unpickling the dataset takes rather than in a fresh import of torch."""
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["umi_policy.dataset"])  # only read when the server starts: the first time
    return ctx


def train(dataset: str | Path, out_dir: str | Path, *, task: str = "toss", cameras: tuple[str, ...] = ("camera0_rgb",),
          low_dim_keys: tuple[str, ...] = LOW_DIM_KEYS, steps: int = 10000, batch_size: int = 64, lr: float = 3e-4,
          encoder_lr_scale: float = 0.1, warmup_steps: int = 500, val_episodes: float = VAL_FRACTION,
          eval_every: int = 500, log_every: int = 50, device: str = "cpu", seed: int = 0,
          max_wall_s: float | None = None, fps: float = UMI_FPS, model_overrides: dict | None = None,
          action_rotation: str = "identity", num_workers: int = 0, augment: bool = True, resume: bool = False,
          init_from: str | Path | None = None, progress=None) -> dict:
    """``resume``: continue ``out_dir``/latest.ckpt (its weights, optimiser state, EMA and step; it is written at
    every evaluation and at the end) up to ``steps``, in chunks of ``max_wall_s``: give the same ``steps`` each
    time to keep one cosine schedule. A resumed run draws other batches and noise than an uninterrupted one.
    ``init_from``: a new run (step 0, a fresh optimiser) that starts from another checkpoint's weights, e.g. a
    policy trained on other demonstrations; its normaliser is fitted to this dataset."""
    if resume and init_from is not None:
        raise ValueError("give either resume (continue this run) or init_from (a new run from another "
                         "checkpoint's weights), not both")
    settings = task_settings(task)
    ds = settings.down_sample_steps(fps)
    with open_replay_buffer(dataset) as root:
        n_episodes = len(episode_bounds(root, dataset))
        image_px = {int(root["data"][k].shape[1]) for k in cameras} if cameras else {224}
    if len(image_px) != 1:
        raise ValueError(f"the cameras {cameras} have different image sizes {sorted(image_px)}")
    val_ids = validation_episodes(n_episodes, val_episodes)
    n_val = len(val_ids)
    common = {"image_keys": tuple(cameras), "image_horizon": settings.image_horizon,
              "proprio_horizon": settings.proprio_horizon, "output_steps": settings.output_steps,
              "down_sample_steps": ds, "low_dim_keys": tuple(low_dim_keys)}
    train_set = UmiDataset(dataset, episodes=list(range(n_episodes - n_val)), **common)
    val_set = UmiDataset(dataset, episodes=val_ids, **common) if n_val else None

    cfg = PolicyConfig(rgb_keys=tuple(cameras), n_obs_steps=settings.image_horizon,
                       low_dim_obs={k: (LOW_DIM_SIZES[k], settings.proprio_horizon) for k in low_dim_keys},
                       image_size_px=image_px.pop(), horizon=settings.output_steps,
                       # UMI's augmentation (random crop and colour jitter in training, centre crop at inference)
                       **(({"crop_ratio": UMI_CROP_RATIO, "color_jitter": UMI_COLOR_JITTER} if augment and cameras
                           else {}) | (model_overrides or {})))
    out_dir = Path(out_dir)
    meta = umi_config(cfg, down_sample_steps=ds, task=task, executed_steps=settings.executed_steps,
                      frequency_hz=settings.frequency_hz)
    prior = _resumable(out_dir / "latest.ckpt", meta) if resume else None
    initial = _initial_weights(Path(init_from), meta) if init_from is not None else None
    start = int(prior.cfg["training"]["step"]) if prior is not None else 0
    if start >= steps:
        raise ValueError(f"{out_dir / 'latest.ckpt'} has already trained {start} steps of --steps {steps}: give "
                         "more steps to continue it")
    torch.manual_seed(seed + start)  # a resumed chunk does not replay the first chunk's draws
    policy = DiffusionPolicy(cfg)
    fit_normalizer(policy.normalizer, train_set, action_rotation)
    if prior is not None:
        policy.load_state_dict(prior.state_dicts["model"])
    if initial is not None:
        missing, unexpected = policy.load_state_dict(initial, strict=False)
        missing = [k for k in missing if not k.startswith("normalizer.")]
        if missing or unexpected:
            raise ValueError(f"{init_from} does not fit this model: weights missing {missing[:3]}, unknown "
                             f"{unexpected[:3]} (of {len(missing)} and {len(unexpected)})")
    policy.to(device)
    enc = [p for p in policy.obs_encoder.parameters() if p.requires_grad]
    rest = [p for n, p in policy.named_parameters() if p.requires_grad and not n.startswith("obs_encoder.")]
    opt = torch.optim.AdamW([{"params": rest, "lr": lr}, {"params": enc, "lr": lr * encoder_lr_scale}],
                            betas=(0.95, 0.999), eps=1e-8, weight_decay=1e-6)
    base_lrs = [g["lr"] for g in opt.param_groups]
    # The weights a server runs: the EMA's, copied in for each evaluation (a copy, not a new policy: building one
    # would draw from torch's generator and change the training's noise).
    ema_policy = copy.deepcopy(policy).to(device).eval()
    if prior is not None:
        opt.load_state_dict(prior.optimizer_state)
        for g, base in zip(opt.param_groups, base_lrs, strict=True):
            g["lr"] = base  # the schedule below scales from the base rates, not from the saved step's
        ema_policy.load_state_dict(prior.state_dicts["ema_model"])
    ema = make_ema(ema_policy)  # its shadow starts at the EMA weights (at a fresh start: the policy's)
    ema.optimization_step = start  # the EMA's decay warm-up goes on where it was
    probe_set, probe_name = (val_set, "val") if val_set is not None else (train_set, "train")
    probe = probe_batch(probe_set, batch_size)
    gen = torch.Generator().manual_seed(seed + start)
    # Workers decode the JPEG-XL frames (each opens its own store: UmiDataset.__getstate__); on a GPU the
    # images are what a step waits for.
    # They start from a fork server, not as forks of this process: a fork of a process that has run threads
    # (torch's pool, a Zenoh session's runtime, a test suite's earlier tests) can wait forever on a lock that no
    # thread of the child will release (once seen in CI: 300 s in a tensor's hand-over from a worker). Python 3.14
    # starts processes this way by default on Linux.
    loading = {"num_workers": num_workers, "persistent_workers": num_workers > 0,
               "pin_memory": str(device).startswith("cuda"),
               "multiprocessing_context": loader_context() if num_workers > 0 else None}
    loader = torch.utils.data.DataLoader(train_set, batch_size=batch_size, shuffle=True, drop_last=False,
                                         generator=gen, **loading)
    val_loader = (torch.utils.data.DataLoader(val_set, batch_size=batch_size, **loading)
                  if val_set is not None else None)
    out_dir.mkdir(parents=True, exist_ok=True)
    # The split travels with the checkpoint: `umi policy eval --episodes val` reads it, whatever fraction was used.
    meta["training"] = {"episodes": n_episodes, "val_episodes": val_ids, "step": start, "steps": steps,
                        "wall_s": float(prior.cfg["training"].get("wall_s", 0.0)) if prior is not None else 0.0}
    if init_from is not None:
        meta["training"]["init_from"] = str(init_from)
    elif prior is not None and "init_from" in prior.cfg["training"]:
        meta["training"]["init_from"] = prior.cfg["training"]["init_from"]  # a resumed fine-tune stays one
    metrics = (out_dir / "metrics.jsonl").open("a" if prior is not None else "w")
    t0, step = time.perf_counter(), start
    # The training loss is summed where it is computed and read at each log line only: a read per step would make
    # the host wait for the device every step, and the device then idles while the host queues the next one.
    loss_sum, n_losses = torch.zeros((), device=device), 0
    wall0 = meta["training"]["wall_s"]  # earlier chunks' training time: wall_s counts the whole run

    def checkpoint() -> Path:  # after an evaluation: ema_policy holds the EMA weights
        meta["training"].update(step=step, wall_s=round(wall0 + time.perf_counter() - t0, 2))
        return save_checkpoint(out_dir / "latest.ckpt", policy, meta, ema_policy.state_dict(), opt)

    def validate() -> float | None:
        if val_loader is None:
            return None
        policy.eval()
        # The same noise each time (comparable across steps), drawn where the model is: a CPU generator cannot
        # feed torch.randn on a CUDA device.
        g = torch.Generator(device=device).manual_seed(1234)
        total, count = 0.0, 0
        with torch.no_grad():
            for obs, action in val_loader:
                obs = {k: v.to(device) for k, v in obs.items()}
                total += float(policy.compute_loss(obs, action.to(device), generator=g)) * len(action)
                count += len(action)
        policy.train()
        return total / max(1, count)

    def action_error() -> dict[str, float]:
        errors = sampled_errors(ema_policy, probe, min(settings.executed_steps, cfg.horizon), device)
        return {f"{probe_name}_{k}": v for k, v in errors.items()}

    stop, final_val, final_errors = False, None, {}
    while not stop:
        for obs, action in loader:
            # Pinned batches on a GPU (pin_memory above): the copies need not wait (the allocator keeps the
            # pinned memory until they are done).
            obs = {k: v.to(device, non_blocking=True) for k, v in obs.items()}
            loss = policy.compute_loss(obs, action.to(device, non_blocking=True))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            scale = _cosine(step, steps, min(warmup_steps, max(1, steps // 10)))
            for g, base in zip(opt.param_groups, base_lrs, strict=True):
                g["lr"] = base * scale
            opt.step()
            ema.step(ema_parameters(policy))
            loss_sum += loss.detach()
            n_losses += 1
            step += 1
            stop = step >= steps or (max_wall_s is not None and time.perf_counter() - t0 >= max_wall_s)
            if step % log_every == 0 or stop:  # the last step is always logged and evaluated
                row = {"step": step, "wall_s": round(wall0 + time.perf_counter() - t0, 2),
                       "train_loss": float(loss_sum) / n_losses, "lr": opt.param_groups[0]["lr"]}
                loss_sum.zero_()
                n_losses = 0
                if step % eval_every == 0 or stop:
                    ema.copy_to(ema_parameters(ema_policy))  # once, for the action errors and the checkpoint
                    row["val_loss"] = final_val = validate()
                    final_errors = action_error()
                    row.update(final_errors)
                    checkpoint()  # a chunk cut off later resumes from here
                metrics.write(json.dumps(row) + "\n")
                metrics.flush()
                if progress is not None:
                    progress(step, steps, row["train_loss"])
            if stop:
                break
    metrics.close()
    ckpt = out_dir / "latest.ckpt"  # written at the last step's evaluation
    result = {"checkpoint": str(ckpt), "steps": step, "resumed_from_step": start,
              "wall_s": time.perf_counter() - t0, "task": task,
              "train_samples": len(train_set), "val_samples": len(val_set) if val_set else 0,
              "episodes": n_episodes, "val_episodes": n_val, "down_sample_steps": ds,
              "final_val_loss": final_val, "final_action_errors": final_errors,
              "device": device}
    (out_dir / "train_result.json").write_text(json.dumps(result, indent=1))
    return result
