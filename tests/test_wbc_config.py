"""A bad WBC configuration is one sentence naming the field and exit code 78 (the launcher does not restart it)."""

from __future__ import annotations

import json

import pytest
from helpers import run_service_to_exit


@pytest.mark.parametrize(("params", "expected"), [
    ({"pose_compensation": {"enabled": True, "robot_model": "other"}},
     "services.wbc.params.pose_compensation.robot_model"),
    ({"pose_compensation": {"enabled": True, "max_horizon_s": -1}}, "services.wbc.params.pose_compensation"),
    ({"controller": "/nonexistent/ctrl"}, "services.wbc.params.controller"),
])
def test_bad_params_are_one_sentence_naming_the_field(tmp_path, params, expected):
    result = run_service_to_exit(tmp_path, "wbc", "umi_wbc.service:WbcService", "c1", json.dumps(params))
    err = result.stderr
    assert result.returncode == 78, err
    # One sentence (libraries may log before it: with MUJOCO_GL=egl, PyOpenGL says which accelerator it lacks).
    errors = [line for line in err.splitlines() if line.startswith("error")]
    assert len(errors) == 1 and expected in errors[0], err
