"""An exported whole-body controller: TorchScript (+ ONNX) and the metadata that says how to feed it.

    controller.json   layout (umi_wbc.obs.ObsLayout), joint order, offsets, gains, action scale, timing, provenance
    controller.pt     TorchScript: actor observation (1, dim) -> action (1, n_joints)
    controller.onnx   the same network for other runtimes

The runtime builds its observation with the same ObsLayout code and refuses a controller whose metadata does not
match what it builds or the robot it drives (one sentence naming the difference).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch

from umi_robots import RobotSpec
from umi_wbc.obs import LayoutMismatch, ObsLayout

METADATA_FORMAT = "umi-wbc-controller/1"
# The trained controller the WBC service loads unless told otherwise (docs/wbc.md says how it was trained).
DEFAULT_CONTROLLER_DIR = Path(__file__).parent / "controllers" / "default"


@dataclass
class Controller:
    policy: torch.jit.ScriptModule
    layout: ObsLayout
    metadata: dict

    def act(self, obs: torch.Tensor) -> torch.Tensor:
        with torch.inference_mode():
            return self.policy(obs)


def controller_metadata(layout: ObsLayout, spec: RobotSpec, **extra) -> dict:
    return {
        "format": METADATA_FORMAT,
        "observation": layout.to_dict(),
        "robot": spec.name,
        "joint_names": list(spec.joint_names),
        "default_joint_pos_rad": list(spec.default_joint_pos_rad),
        "kp": list(spec.kp),
        "kd": list(spec.kd),
        "action_scale": spec.action_scale,
        **extra,
    }


def check_against_spec(metadata: dict, spec: RobotSpec) -> None:
    for key, ours in (("robot", spec.name), ("joint_names", list(spec.joint_names)),
                      ("default_joint_pos_rad", list(spec.default_joint_pos_rad)), ("kp", list(spec.kp)),
                      ("kd", list(spec.kd)), ("action_scale", spec.action_scale)):
        if metadata.get(key) != ours:
            raise LayoutMismatch(f"the controller's {key} is {metadata.get(key)!r}, the robot spec says {ours!r}: "
                                 "it was trained for another robot configuration")


def load_controller(directory: str | Path, spec: RobotSpec, expected: ObsLayout | None = None) -> Controller:
    directory = Path(directory)
    meta_path = directory / "controller.json"
    try:
        metadata = json.loads(meta_path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{meta_path} does not exist: a controller directory holds controller.json and "
                                "controller.pt (umi wbc train writes them)") from None
    except json.JSONDecodeError as exc:
        raise LayoutMismatch(f"{meta_path} is not valid JSON ({exc})") from None
    if metadata.get("format") != METADATA_FORMAT:
        raise LayoutMismatch(f"{meta_path}: format {metadata.get('format')!r} is not {METADATA_FORMAT!r}")
    check_against_spec(metadata, spec)
    layout = ObsLayout.from_dict(metadata["observation"])
    if expected is not None:
        expected.check_compatible(layout)
    policy = torch.jit.load(str(directory / "controller.pt"), map_location="cpu")
    policy.eval()
    out = policy(torch.zeros(1, layout.dim))
    if tuple(out.shape) != (1, spec.n_joints):
        raise LayoutMismatch(f"{directory / 'controller.pt'} maps {layout.dim} inputs to {tuple(out.shape)}, "
                             f"not (1, {spec.n_joints})")
    return Controller(policy, layout, metadata)
