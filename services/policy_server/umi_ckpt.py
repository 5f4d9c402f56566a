"""UMI's own checkpoints (.ckpt) read without hydra, without dill and without running pickled code.

A UMI checkpoint is ``torch.save`` (with ``pickle_module=dill``) of ``{"cfg": OmegaConf config, "state_dicts":
{"model", "ema_model"[, "optimizer"]}, "pickles": {name: dill bytes}}`` (facts/umi-formats.md). We load it with
torch's weights-only unpickler, which builds nothing but tensors, containers and the classes allowed below:
OmegaConf's config and node classes, and dill's name lookup of builtin types (``dill._dill._load_type``),
replaced by a table of the builtin types a config holds. The workspace's own pickles stay bytes, never loaded.
A file that refers to anything else is refused with the name of what it refers to.

The config's ``${eval:'...'}`` interpolations (UMI registers Python's eval for them) are evaluated as arithmetic
only (numbers, + - * / // % **, min, max, abs, round, int, float, lists and tuples of those).

The policy built from a checkpoint is umi_policy.diffusion.DiffusionPolicy, whose module tree is UMI's: the
chosen state dict (the EMA weights by default, as UMI deploys) loads by name, strictly.
"""

from __future__ import annotations

import ast
import codecs
import collections
import logging
import operator
import typing
from dataclasses import dataclass
from pathlib import Path

import torch

from umi_policy.augment import Augmentation, from_umi_transforms, umi_transforms
from umi_policy.diffusion import DiffusionPolicy, PolicyConfig

log = logging.getLogger(__name__)

_BUILTIN_TYPES = {t.__name__: t for t in (dict, list, tuple, set, int, float, str, bool, bytes, object, type(None))}


class CheckpointError(ValueError):
    """The file is not a UMI checkpoint this loader can use; the message says what it found and what to do."""


def _load_type(name: str) -> type:
    """Stands in for dill._dill._load_type, which looks a type up by name: only builtin types, no import."""
    if name not in _BUILTIN_TYPES:
        raise CheckpointError(f"the checkpoint refers to the type {name!r} through dill; only builtin types are "
                              "read (a config should hold nothing else)")
    return _BUILTIN_TYPES[name]


def _safe_globals() -> list:
    from omegaconf import DictConfig, ListConfig, base, nodes

    node_classes = [c for c in vars(nodes).values() if isinstance(c, type) and issubclass(c, nodes.Node)]
    return [DictConfig, ListConfig, base.Metadata, base.ContainerMetadata, *node_classes, typing.Any,
            collections.OrderedDict, collections.defaultdict, *_BUILTIN_TYPES.values(),
            (codecs.encode, "_codecs.encode"), (_load_type, "dill._dill._load_type")]


# --- ${eval:...} as arithmetic ------------------------------------------------------------------------------
_BINARY = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv,
           ast.FloorDiv: operator.floordiv, ast.Mod: operator.mod, ast.Pow: operator.pow}
_CALLS = {"min": min, "max": max, "abs": abs, "round": round, "int": int, "float": float}


def _arith(node: ast.AST):
    if isinstance(node, ast.Expression):
        return _arith(node.body)
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float, bool, str)):
        return node.value
    if isinstance(node, ast.BinOp) and type(node.op) in _BINARY:
        return _BINARY[type(node.op)](_arith(node.left), _arith(node.right))
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        v = _arith(node.operand)
        return -v if isinstance(node.op, ast.USub) else v
    if isinstance(node, (ast.List, ast.Tuple)):
        return [_arith(e) for e in node.elts]
    if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in _CALLS
            and not node.keywords):
        return _CALLS[node.func.id](*(_arith(a) for a in node.args))
    raise CheckpointError(f"the config's ${{eval:...}} holds {ast.dump(node)[:80]}, which is not arithmetic: "
                          "this loader evaluates numbers, + - * / // % **, min, max, abs, round, int, float")


def eval_arithmetic(expr: str):
    try:
        tree = ast.parse(str(expr), mode="eval")
    except SyntaxError as exc:
        raise CheckpointError(f"the config's ${{eval:{expr!r}}} is not an expression: {exc.msg}") from exc
    return _arith(tree)


def _resolve(cfg) -> dict:
    from omegaconf import OmegaConf

    register = getattr(OmegaConf, "register_resolver", None) or OmegaConf.register_new_resolver
    try:
        register("eval", eval_arithmetic, replace=True)
    except TypeError:  # omegaconf versions differ in the keyword
        register("eval", eval_arithmetic)
    return OmegaConf.to_container(cfg, resolve=True)


# --- reading ------------------------------------------------------------------------------------------------
@dataclass
class UmiCheckpoint:
    path: Path
    cfg: dict  # the config, interpolations resolved
    state_dicts: dict[str, dict[str, torch.Tensor]]
    policy_cfg: PolicyConfig
    optimizer_state: dict | None = None  # what training resumes from (umi_policy.train)

    def state_dict(self, ema: bool = True) -> dict[str, torch.Tensor]:
        key = "ema_model" if ema and "ema_model" in self.state_dicts else "model"
        return self.state_dicts[key]

    def summary(self) -> dict:
        """What `umi policy inspect` prints: encoder, horizons, action dimension, parameter counts."""
        sd = self.state_dict()
        counts = collections.Counter()
        for name, t in sd.items():
            if isinstance(t, torch.Tensor) and not name.startswith("normalizer."):
                counts[name.split(".")[0]] += t.numel()
        c = self.policy_cfg
        return {
            "path": str(self.path), "format": "umi .ckpt", "encoder": c.encoder if c.rgb_keys else None,
            "cameras": list(c.rgb_keys), "image_size_px": c.image_size_px if c.rgb_keys else None,
            "image_horizon": c.n_obs_steps if c.rgb_keys else None,
            "low_dim_obs": {k: {"dim": d, "horizon": h} for k, (d, h) in sorted(c.low_dim_obs.items())},
            "action_dim": c.action_dim, "action_horizon": c.horizon, "num_inference_steps": c.num_inference_steps,
            "down_dims": list(c.down_dims),
            "crop_ratio": c.crop_ratio if c.rgb_keys else None, "color_jitter": list(c.color_jitter)
            if c.rgb_keys and c.color_jitter else None, "state_dicts": sorted(self.state_dicts),
            "weights": "ema_model" if "ema_model" in self.state_dicts else "model",
            "parameters": {"obs_encoder": counts.get("obs_encoder", 0), "model": counts.get("model", 0),
                           "total": sum(counts.values())},
        }


def policy_config(cfg: dict, path: Path) -> PolicyConfig:
    def need(d: dict, key: str, where: str):
        if not isinstance(d, dict) or key not in d:
            raise CheckpointError(f"{path}: the config has no {where}{key}; is this a UMI diffusion-policy "
                                  "checkpoint (train_diffusion_unet_timm)?")
        return d[key]

    policy = need(cfg, "policy", "")
    shape_meta = policy.get("shape_meta") or need(cfg, "shape_meta", "")
    obs = need(shape_meta, "obs", "shape_meta.")
    action = need(shape_meta, "action", "shape_meta.")
    rgb, low, image_px, image_horizon = [], {}, 224, None
    for key, meta in obs.items():
        if meta.get("ignore_by_policy"):
            continue
        kind = meta.get("type", "low_dim")
        if kind == "rgb":
            rgb.append(key)
            image_px = int(meta["shape"][-1])
            image_horizon = int(meta.get("horizon", 1))
        elif kind == "low_dim":
            low[key] = (int(meta["shape"][-1]), int(meta.get("horizon", 1)))
        else:
            raise CheckpointError(f"{path}: observation {key!r} has type {kind!r}; only rgb and low_dim are known")
    enc = policy.get("obs_encoder", {})
    aggregation = enc.get("feature_aggregation")
    if rgb and aggregation not in (None, "cls"):
        raise CheckpointError(f"{path}: the encoder's feature_aggregation is {aggregation!r}; this policy takes a "
                              "ViT's CLS token (None) or a CNN's spatial mean, not that yet")
    augment, skipped = from_umi_transforms(enc.get("transforms"))
    if skipped:
        log.info("%s: obs_encoder.transforms %s are training augmentations this policy does not know; left out",
                 path, skipped)
    sched = policy.get("noise_scheduler", {})
    if sched.get("prediction_type", "epsilon") != "epsilon":
        raise CheckpointError(f"{path}: the scheduler predicts {sched['prediction_type']!r}; only epsilon is "
                              "supported")
    return PolicyConfig(
        rgb_keys=tuple(rgb), n_obs_steps=image_horizon or max((h for _, h in low.values()), default=1),
        low_dim_obs=low, image_size_px=image_px, encoder=str(enc.get("model_name", PolicyConfig.encoder)),
        encoder_weights=None, crop_ratio=augment.crop_ratio, color_jitter=augment.color_jitter,
        action_dim=int(action["shape"][-1]), horizon=int(action.get("horizon", 16)),
        down_dims=tuple(int(d) for d in policy.get("down_dims", PolicyConfig.down_dims)),
        kernel_size=int(policy.get("kernel_size", 5)), n_groups=int(policy.get("n_groups", 8)),
        diffusion_step_embed_dim=int(policy.get("diffusion_step_embed_dim", 128)),
        cond_predict_scale=bool(policy.get("cond_predict_scale", True)),
        num_train_timesteps=int(sched.get("num_train_timesteps", 50)),
        num_inference_steps=int(policy.get("num_inference_steps", 16)),
        beta_schedule=str(sched.get("beta_schedule", "squaredcos_cap_v2")),
        beta_start=float(sched.get("beta_start", 0.0001)), beta_end=float(sched.get("beta_end", 0.02)),
        clip_sample=bool(sched.get("clip_sample", True)), set_alpha_to_one=bool(sched.get("set_alpha_to_one", True)),
        steps_offset=int(sched.get("steps_offset", 0)),
    )


def read_checkpoint(path: str | Path) -> UmiCheckpoint:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path} does not exist (a UMI checkpoint is a .ckpt file)")
    try:
        with torch.serialization.safe_globals(_safe_globals()):
            payload = torch.load(path, map_location="cpu", weights_only=True)
    except CheckpointError:
        raise
    except Exception as exc:  # an UnpicklingError naming a global we do not build, or not a torch file at all
        first = str(exc).strip().splitlines()
        hint = next((line.strip() for line in first if "GLOBAL" in line or "Unsupported" in line), first[-1][:200]
                    if first else type(exc).__name__)
        raise CheckpointError(f"{path} cannot be read as a UMI checkpoint without running its pickled code: "
                              f"{hint}") from exc
    if not isinstance(payload, dict) or "cfg" not in payload or "state_dicts" not in payload:
        found = sorted(payload) if isinstance(payload, dict) else type(payload).__name__
        raise CheckpointError(f"{path} is a torch file but not a UMI checkpoint (it holds {found}; a UMI .ckpt "
                              "holds cfg, state_dicts and pickles)")
    cfg = _resolve(payload["cfg"])
    state_dicts = {k: v for k, v in payload["state_dicts"].items() if k in ("model", "ema_model")}
    if "model" not in state_dicts:
        raise CheckpointError(f"{path} has no model state dict (it has: {', '.join(payload['state_dicts'])})")
    return UmiCheckpoint(path, cfg, state_dicts, policy_config(cfg, path), payload["state_dicts"].get("optimizer"))


def load_policy(path: str | Path | UmiCheckpoint, ema: bool = True,
                device: str | torch.device = "cpu") -> DiffusionPolicy:
    """The policy of a UMI checkpoint (a path, or one read_checkpoint already read: the file is read once), its
    weights loaded (EMA by default), in eval mode."""
    ckpt = path if isinstance(path, UmiCheckpoint) else read_checkpoint(path)
    policy = DiffusionPolicy(ckpt.policy_cfg)
    try:
        missing, unexpected = policy.load_state_dict(ckpt.state_dict(ema), strict=False)
    except RuntimeError as exc:  # shapes that differ from what the config builds
        detail = next((line.strip() for line in str(exc).splitlines() if "size mismatch" in line), str(exc)[:200])
        raise CheckpointError(f"{ckpt.path}: its weights do not map onto the policy its config describes: "
                              f"{detail}") from exc
    if missing or unexpected:
        def some(names: list[str]) -> str:
            return ", ".join(names[:5]) + (f" and {len(names) - 5} more" if len(names) > 5 else "") or "none"

        raise CheckpointError(f"{ckpt.path}: its weights do not map onto this policy: missing {some(missing)}; "
                              f"unexpected {some(unexpected)}")
    return policy.to(device).eval()


# --- writing (our own checkpoints, in the same format) -------------------------------------------------------
def umi_config(cfg: PolicyConfig, *, down_sample_steps: int, task: str | None = None,
               executed_steps: int | None = None, frequency_hz: float | None = None) -> dict:
    """A config in the layout of UMI's train_diffusion_unet_timm workspace (the keys read_checkpoint reads),
    plus what serving needs (the task's executed steps and rate, under ``serving``)."""
    obs: dict = {}
    for key in cfg.rgb_keys:
        obs[key] = {"shape": [3, cfg.image_size_px, cfg.image_size_px], "horizon": cfg.n_obs_steps, "type": "rgb",
                    "latency_steps": 0, "down_sample_steps": down_sample_steps}
    for key, (dim, horizon) in cfg.low_dim_obs.items():
        obs[key] = {"shape": [dim], "horizon": horizon, "type": "low_dim", "latency_steps": 0,
                    "down_sample_steps": down_sample_steps}
    shape_meta = {"obs": obs, "action": {"shape": [cfg.action_dim], "horizon": cfg.horizon,
                                         "down_sample_steps": down_sample_steps, "rotation_rep": "rotation_6d"}}
    return {
        "name": "train_diffusion_unet_timm", "task_name": task or "custom", "shape_meta": shape_meta,
        "serving": {"executed_steps": executed_steps, "frequency_hz": frequency_hz},
        "policy": {
            "shape_meta": shape_meta,
            "noise_scheduler": {"num_train_timesteps": cfg.num_train_timesteps, "beta_start": cfg.beta_start,
                                "beta_end": cfg.beta_end, "beta_schedule": cfg.beta_schedule,
                                "clip_sample": cfg.clip_sample, "set_alpha_to_one": cfg.set_alpha_to_one,
                                "steps_offset": cfg.steps_offset, "prediction_type": "epsilon"},
            "obs_encoder": {"model_name": cfg.encoder, "global_pool": "", "feature_aggregation": None,
                            "transforms": umi_transforms(Augmentation(cfg.crop_ratio, cfg.color_jitter))},
            "num_inference_steps": cfg.num_inference_steps, "obs_as_global_cond": True,
            "diffusion_step_embed_dim": cfg.diffusion_step_embed_dim, "down_dims": list(cfg.down_dims),
            "kernel_size": cfg.kernel_size, "n_groups": cfg.n_groups, "cond_predict_scale": cfg.cond_predict_scale,
        },
    }


def save_checkpoint(path: str | Path, policy: DiffusionPolicy, cfg: dict, ema_state: dict | None = None,
                    optimizer: torch.optim.Optimizer | None = None) -> Path:
    """UMI's payload ({"cfg", "state_dicts", "pickles"}) with plain pickle: read_checkpoint and UMI's own
    tools read it."""
    from omegaconf import OmegaConf

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # On the host: a checkpoint written during GPU training reads anywhere.
    state_dicts = {"model": {k: v.detach().cpu() for k, v in policy.state_dict().items()}}
    if ema_state is not None:
        state_dicts["ema_model"] = {k: v.detach().cpu() for k, v in ema_state.items()}
    if optimizer is not None:
        state_dicts["optimizer"] = optimizer.state_dict()
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save({"cfg": OmegaConf.create(cfg), "state_dicts": state_dicts, "pickles": {}}, tmp)
    tmp.replace(path)  # a reader never sees half a file
    return path
