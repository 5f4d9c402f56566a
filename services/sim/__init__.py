"""The robot interface in simulation (import name ``umi_sim``): MuJoCo on a CPU, MuJoCo Warp on a GPU.

Headless rendering (the wrist camera) uses EGL unless MUJOCO_GL says otherwise; MuJoCo reads the variable when
it is first imported, so it is set here, before any submodule imports mujoco.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
