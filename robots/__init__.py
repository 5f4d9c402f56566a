"""Robot models and specs (import name ``umi_robots``): ``robots/<name>/`` holds the MJCF and the spec."""

from __future__ import annotations

import importlib

from umi_robots.spec import CameraSpec, RobotSpec

KNOWN_ROBOTS = ("go2_arx5",)


def load_spec(name: str = "go2_arx5") -> RobotSpec:
    if name not in KNOWN_ROBOTS:
        raise ValueError(f"unknown robot model {name!r}: known models are {', '.join(KNOWN_ROBOTS)}")
    return importlib.import_module(f"umi_robots.{name}.spec").SPEC


__all__ = ["KNOWN_ROBOTS", "CameraSpec", "RobotSpec", "load_spec"]
