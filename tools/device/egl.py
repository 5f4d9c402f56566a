"""Whether MuJoCo renders offscreen with EGL on this machine (the GPU machine has the NVIDIA driver's EGL vendor
library but no GL loaders until `.dev/gl`'s packages are unpacked: tools/device/policy_carry.sh): a tiny scene
rendered in a child process, so that a failing driver cannot take the job down."""

from __future__ import annotations

import os
import subprocess
import sys

PROBE = ("import mujoco; m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom size=\"1\"/></worldbody>"
         "</mujoco>'); r = mujoco.Renderer(m, 32, 32); r.update_scene(mujoco.MjData(m)); r.render()")


def egl_renders() -> tuple[bool, str]:
    """(works, the child's stderr tail)."""
    probe = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=120,
                           env={**os.environ, "MUJOCO_GL": "egl"})
    return probe.returncode == 0, probe.stderr.strip()[-800:]
