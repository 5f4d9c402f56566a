"""The committed controller (services/wbc/controllers/default) evaluated on this CPU agrees with its 500-episode eval.

That evaluation is docs/results/wbc/eval_toss.json: 500 held-out tosses of the toss generator's version then
(its JSON says which), on MuJoCo Warp on CUDA (its `device`; for the controller trained on version 3 before
the long episodes, on the CPU: docs/wbc.md, "Trained on version 3"). A few CPU episodes of the same evaluation
(the first trajectories of the same held-out set) must land within that evaluation's episode-to-episode
spread: a broken export, a layout drift or a CPU/GPU physics difference would move them out of it.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from umi_traj.generators import generate
from umi_wbc.controller import DEFAULT_CONTROLLER_DIR
from umi_wbc.train.eval import evaluate

ROOT = Path(__file__).resolve().parents[1]
EVAL_500 = ROOT / "docs" / "results" / "wbc" / "eval_toss.json"  # the default controller's eval (500 episodes)
EPISODES = 4


def test_cpu_eval_of_the_default_controller_agrees_with_its_500_episode_eval(tmp_path):
    ref = json.loads(EVAL_500.read_text())
    meta = json.loads((DEFAULT_CONTROLLER_DIR / "controller.json").read_text())
    assert meta["env_steps"] == ref["train"]["env_steps"], "the eval JSON is not the default controller's"
    # The held-out set is toss seed 1, made by the generator version that evaluation used (its JSON says which;
    # the one committed before it said was on version 2: docs/wbc.md, "Trained on version 2"); trajectory k of a
    # set does not depend on how many are generated.
    version = (ref.get("trajectories_generator") or {}).get("version", 2)
    generate("toss", count=EPISODES, seed=1, version=version).save(tmp_path / "toss_eval.npz")
    cpu = evaluate(DEFAULT_CONTROLLER_DIR, tmp_path / "toss_eval.npz", episodes=EPISODES, device="cpu",
                   episode_s=ref["episode_s"])
    print(json.dumps({"cpu": cpu, "eval_500": {k: ref[k] for k in ("pos_err_cm", "orn_err_deg", "survival_pct")}}))
    for key, floor in (("pos_err_cm", 0.5), ("orn_err_deg", 1.0)):
        # 3 standard errors of a mean of EPISODES episodes, plus a floor for the spread of so few.
        tolerance = 3.0 * ref[f"{key}_episode_std"] / math.sqrt(EPISODES) + floor
        assert abs(cpu[key] - ref[key]) <= tolerance, (key, cpu[key], ref[key], tolerance)
    # The breakdown adds up: the bands cover every counted step after the first (a speed needs two), so their
    # step-weighted error times those steps plus each episode's first step (the start pose's TCP is tens of cm
    # from the trajectory's first target: under a metre) is the whole error; a mean offset is never longer than
    # the mean distance.
    bands = cpu["pos_err_cm_by_target_speed"]
    assert sum(b["steps_pct"] for b in bands.values()) == pytest.approx(100.0)
    weighted = sum(b["steps_pct"] * b["pos_err_cm"] for b in bands.values() if b["pos_err_cm"] is not None) / 100.0
    assert cpu["survival_pct"] == 100.0  # every episode counts all its steps (of the 500: 99.8 % on the GPU)
    steps = round(ref["episode_s"] / meta["policy_dt_s"])
    first_step_err_cm = cpu["pos_err_cm"] * steps - weighted * (steps - 1)
    assert 0.0 <= first_step_err_cm <= 100.0, first_step_err_cm
    assert math.hypot(*cpu["pos_bias_cm"]) <= cpu["pos_err_cm"]
    assert bands["0-0.1"]["steps_pct"] > 50.0  # tosses hold still most of the time
    # A toss's segments, from its events, in order; they cover every counted step and add up to the mean error.
    seg = cpu["pos_err_cm_by_segment"]
    assert list(seg) == ["start-grasp", "grasp-windup", "windup-throw_start", "throw_start-release",
                         "release-follow_through_end", "follow_through_end-rest", "rest-end"]
    assert sum(v["steps_pct"] for v in seg.values()) == pytest.approx(100.0)
    assert sum(v["err_share_pct"] for v in seg.values()) == pytest.approx(100.0)
