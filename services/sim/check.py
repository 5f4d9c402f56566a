"""`umi sim check`: the robot model's vital numbers and a 10 s stand at the home pose on each backend.

The stand starts from the home keyframe (a kinematic pose, trunk level a few mm above the ground) under the spec's
default PD. The first second is settling: the robot drops onto its feet and sags to the equilibrium of its PD
gains. The drift is measured after it: the largest |trunk height - trunk height at 1 s| over the remaining time.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from umi_robots import load_spec
from umi_sim.backend import make_backend
from umi_sim.model import RobotModel

SETTLE_S = 1.0


@dataclass
class StandResult:
    backend: str
    device: str
    total_mass_kg: float
    n_joints: int
    stand_seconds: float
    stand_height_m: float  # trunk height at the end
    stand_height_drift_m: float
    non_foot_contacts: list[str]  # bodies other than feet that touched anything during the stand
    physics_steps_per_s: float


def stand_check(backend: str = "mujoco", seconds: float = 10.0, device: str | None = None,
                robot_model: str = "go2_arx5", sample_every: int = 10) -> StandResult:
    import time

    model = RobotModel(load_spec(robot_model))
    sim = make_backend(backend, model, n_robots=1, device=device)
    n_steps = round(seconds / sim.dt_s)
    settle_step = round(SETTLE_S / sim.dt_s)
    heights, touched = [], set()
    settled_height = None
    t0 = time.perf_counter()
    for k in range(0, n_steps, sample_every):
        sim.step(min(sample_every, n_steps - k))
        s = sim.state(0)
        touched.update(s.non_foot_contacts)
        if settled_height is None and k + sample_every >= settle_step:
            settled_height = s.base_pos_m[2]
        elif settled_height is not None:
            heights.append(s.base_pos_m[2])
    elapsed = time.perf_counter() - t0
    drift = float(np.max(np.abs(np.asarray(heights) - settled_height))) if heights else 0.0
    return StandResult(
        backend=backend,
        device=str(getattr(sim, "device", "cpu")),
        total_mass_kg=model.total_mass_kg,
        n_joints=model.n_joints,
        stand_seconds=seconds,
        stand_height_m=float(sim.state(0).base_pos_m[2]),
        stand_height_drift_m=drift,
        non_foot_contacts=sorted(touched),
        physics_steps_per_s=n_steps / elapsed,
    )


def run_check(backends: list[str], seconds: float = 10.0, device: str | None = None) -> dict[str, dict]:
    return {b: asdict(stand_check(b, seconds, device=device)) for b in backends}
