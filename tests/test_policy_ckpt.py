"""UMI checkpoints (issue 6, item 2): a .ckpt written exactly as UMI writes one (torch.save with dill of cfg +
state_dicts + pickles, an OmegaConf config with interpolations and ${eval:...}) is read without hydra, dill or its
pickled code, mapped onto our policy, and predicts what the policy that wrote it predicts.

Low-dim-only policies: the camera encoder needs timm, which this machine cannot import (see
tests/test_policy_model.py)."""

from __future__ import annotations

import json
import os

import dill
import pytest
import torch
from omegaconf import OmegaConf

from umi_policy.diffusion import DiffusionPolicy, PolicyConfig
from umi_policy.pose_repr import ROT6D
from umi_policy.umi_ckpt import CheckpointError, eval_arithmetic, load_policy, read_checkpoint

SMALL = {"down_dims": [32, 64], "diffusion_step_embed_dim": 16, "kernel_size": 3, "n_groups": 4}


def umi_cfg() -> dict:
    """The shape of UMI's train_diffusion_unet_timm_umi_workspace config (task umi), low-dim keys only."""
    low = {"type": "low_dim", "horizon": "${task.low_dim_obs_horizon}",
           "latency_steps": "${eval:'(${task.camera_obs_latency} - ${task.robot_obs_latency}) * 60'}",
           "down_sample_steps": "${task.obs_down_sample_steps}"}
    return {
        "name": "train_diffusion_unet_timm",
        "_target_": "diffusion_policy.workspace.train_diffusion_unet_image_workspace.TrainDiffusionUnetImageWorkspace",
        "task": {"name": "umi", "camera_obs_latency": 0.125, "robot_obs_latency": 0.0001, "obs_down_sample_steps": 3,
                 "low_dim_obs_horizon": 2, "img_obs_horizon": 2, "action_horizon": 16,
                 "shape_meta": {"obs": {"robot0_eef_pos": {**low, "shape": [3]},
                                        "robot0_eef_rot_axis_angle": {**low, "raw_shape": [3], "shape": [6],
                                                                      "rotation_rep": "rotation_6d"},
                                        "robot0_gripper_width": {**low, "shape": [1]}},
                                "action": {"shape": [10], "horizon": "${task.action_horizon}",
                                           "rotation_rep": "rotation_6d"}}},
        "shape_meta": "${task.shape_meta}",
        "policy": {"_target_": "diffusion_policy.policy.diffusion_unet_timm_policy.DiffusionUnetTimmPolicy",
                   "shape_meta": "${shape_meta}",
                   "noise_scheduler": {"_target_": "diffusers.DDIMScheduler", "num_train_timesteps": 50,
                                       "beta_start": 0.0001, "beta_end": 0.02, "beta_schedule": "squaredcos_cap_v2",
                                       "clip_sample": True, "set_alpha_to_one": True, "steps_offset": 0,
                                       "prediction_type": "epsilon"},
                   "obs_encoder": {"_target_": "diffusion_policy.model.vision.timm_obs_encoder.TimmObsEncoder",
                                   "shape_meta": "${shape_meta}", "model_name": "vit_base_patch16_clip_224.openai",
                                   "pretrained": True, "global_pool": "", "feature_aggregation": None,
                                   "transforms": [{"type": "RandomCrop", "ratio": 0.95},
                                                  {"_target_": "torchvision.transforms.ColorJitter",
                                                   "brightness": 0.3, "contrast": 0.4, "saturation": 0.5,
                                                   "hue": 0.08}]},
                   "num_inference_steps": 16, "obs_as_global_cond": True, **SMALL, "cond_predict_scale": True},
    }


def reference_policy() -> tuple[DiffusionPolicy, dict]:
    cfg = PolicyConfig(rgb_keys=(), low_dim_obs={"robot0_eef_pos": (3, 2), "robot0_eef_rot_axis_angle": (6, 2),
                                                 "robot0_gripper_width": (1, 2)}, horizon=16,
                       **{k: tuple(v) if isinstance(v, list) else v for k, v in SMALL.items()})
    torch.manual_seed(0)
    policy = DiffusionPolicy(cfg)
    g = torch.Generator().manual_seed(1)
    obs = {"robot0_eef_pos": torch.rand(4, 2, 3, generator=g),
           "robot0_eef_rot_axis_angle": torch.rand(4, 2, 6, generator=g),
           "robot0_gripper_width": torch.rand(4, 2, 1, generator=g) * 0.08}
    for key, v in obs.items():
        policy.normalizer.fit_range(key, v, identity_dims=slice(None) if "rot" in key else None)
    policy.normalizer.fit_range("action", torch.rand(100, 16, 10, generator=g), identity_dims=ROT6D)
    return policy, obs


def write_umi_ckpt(path, policy: DiffusionPolicy, cfg: dict | None = None, extra=None) -> None:
    ema = {k: v + 0.01 if v.is_floating_point() and not k.startswith("normalizer.") else v
           for k, v in policy.state_dict().items()}
    payload = {"cfg": OmegaConf.create(cfg or umi_cfg()),
               "state_dicts": {"model": policy.state_dict(), "ema_model": ema,
                               "optimizer": torch.optim.AdamW(policy.parameters()).state_dict()},
               "pickles": {"_output_dir": dill.dumps("/data/outputs/2024.01.01/umi")}}
    if extra is not None:
        payload["pickles"]["evil"] = extra
    with open(path, "wb") as f:
        torch.save(payload, f, pickle_module=dill)


def test_a_umi_checkpoint_loads_and_predicts_as_the_policy_that_wrote_it(tmp_path):
    policy, obs = reference_policy()
    write_umi_ckpt(tmp_path / "latest.ckpt", policy)
    ckpt = read_checkpoint(tmp_path / "latest.ckpt")
    assert ckpt.cfg["policy"]["shape_meta"]["obs"]["robot0_eef_pos"]["latency_steps"] == pytest.approx(7.494)
    c = ckpt.policy_cfg
    assert (c.horizon, c.action_dim, c.n_obs_steps, c.rgb_keys) == (16, 10, 2, ())
    assert c.low_dim_obs["robot0_eef_rot_axis_angle"] == (6, 2)  # the policy-side shape (6D), not raw_shape
    assert (c.crop_ratio, c.color_jitter) == (0.95, (0.3, 0.4, 0.5, 0.08))  # its transforms, read
    loaded = load_policy(tmp_path / "latest.ckpt", ema=False)
    ref = policy.predict_action(obs, generator=torch.Generator().manual_seed(5))
    out = loaded.predict_action(obs, generator=torch.Generator().manual_seed(5))
    assert torch.allclose(out, ref, atol=1e-6)
    # The EMA weights are the default, as UMI deploys them: another prediction.
    ema_out = load_policy(tmp_path / "latest.ckpt").predict_action(obs, generator=torch.Generator().manual_seed(5))
    assert (ema_out - ref).abs().max() > 1e-4


def test_inspect_prints_what_the_checkpoint_holds(tmp_path):
    from helpers import umi_cli

    policy, _ = reference_policy()
    write_umi_ckpt(tmp_path / "latest.ckpt", policy)
    out = umi_cli("policy", "inspect", str(tmp_path / "latest.ckpt"), "--json", timeout_s=120)
    assert out.returncode == 0, out.stderr
    s = json.loads(out.stdout.strip().splitlines()[-1])
    assert s["action_dim"] == 10 and s["action_horizon"] == 16 and s["weights"] == "ema_model"
    assert s["parameters"]["model"] == sum(p.numel() for p in policy.model.parameters())
    assert s["low_dim_obs"]["robot0_gripper_width"] == {"dim": 1, "horizon": 2}
    table = umi_cli("policy", "inspect", str(tmp_path / "latest.ckpt"), timeout_s=120)
    assert table.returncode == 0 and "U-Net" in table.stdout
    bad = umi_cli("policy", "inspect", str(tmp_path / "nothing.ckpt"), timeout_s=120)
    assert bad.returncode != 0 and "does not exist" in bad.stderr


class _Evil:
    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_pickled_code_is_refused_not_run(tmp_path):
    """A checkpoint whose payload would run a command when unpickled: refused, naming what it refers to."""
    policy, _ = reference_policy()
    evil = _Evil()
    evil.marker = tmp_path / "ran"
    _Evil.marker = evil.marker
    write_umi_ckpt(tmp_path / "evil.ckpt", policy, extra=evil)
    with pytest.raises(CheckpointError, match="without running its pickled code"):
        read_checkpoint(tmp_path / "evil.ckpt")
    assert not evil.marker.exists()


def test_files_that_are_not_umi_checkpoints_get_one_clear_error(tmp_path):
    torch.save({"weights": torch.zeros(2)}, tmp_path / "plain.pt")
    with pytest.raises(CheckpointError, match="not a UMI checkpoint"):
        read_checkpoint(tmp_path / "plain.pt")
    (tmp_path / "text.ckpt").write_text("hello")
    with pytest.raises(CheckpointError, match="cannot be read"):
        read_checkpoint(tmp_path / "text.ckpt")
    policy, _ = reference_policy()
    cfg = umi_cfg()
    cfg["policy"]["noise_scheduler"]["prediction_type"] = "sample"
    write_umi_ckpt(tmp_path / "sample.ckpt", policy, cfg)
    with pytest.raises(CheckpointError, match="only epsilon"):
        read_checkpoint(tmp_path / "sample.ckpt")
    cfg = umi_cfg()
    cfg["policy"]["down_dims"] = [32, 128]  # not the weights' U-Net
    write_umi_ckpt(tmp_path / "other.ckpt", policy, cfg)
    with pytest.raises(CheckpointError, match="do not map onto the policy its config describes: size mismatch"):
        load_policy(tmp_path / "other.ckpt")


def test_eval_interpolations_are_arithmetic_only():
    assert eval_arithmetic("(0.125 - 0.0001) * 60") == pytest.approx(7.494)
    assert eval_arithmetic("max(2, 4) // 2") == 2 and eval_arithmetic("[1, 2 * 3]") == [1, 6]
    for expr in ("__import__('os').system('true')", "open('/etc/passwd')", "[x for x in range(3)]"):
        with pytest.raises(CheckpointError, match="not arithmetic"):
            eval_arithmetic(expr)
