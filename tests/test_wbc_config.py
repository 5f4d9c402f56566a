"""A bad WBC configuration is one sentence naming the field and exit code 78 (the launcher does not restart it)."""

from __future__ import annotations

import json
import subprocess

import pytest
from helpers import start_service


@pytest.mark.parametrize(("params", "expected"), [
    ({"pose_compensation": {"enabled": True, "robot_model": "other"}},
     "services.wbc.params.pose_compensation.robot_model"),
    ({"pose_compensation": {"enabled": True, "max_horizon_s": -1}}, "services.wbc.params.pose_compensation"),
    ({"controller": "/nonexistent/ctrl"}, "services.wbc.params.controller"),
])
def test_bad_params_are_one_sentence_naming_the_field(tmp_path, params, expected):
    proc, _ = start_service(tmp_path, "wbc", "umi_wbc.service:WbcService", "c1", json.dumps(params),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    assert proc.returncode == 78, err
    # One sentence (libraries may log before it: with MUJOCO_GL=egl, PyOpenGL says which accelerator it lacks).
    errors = [line for line in err.splitlines() if line.startswith("error")]
    assert len(errors) == 1 and expected in errors[0], err
