"""MuJoCo Warp backend: n robots, one world each, stepped together on a GPU (or, slowly, on the CPU).

The PD law runs as a Warp kernel between ``step2`` and ``step1`` of every physics step, on per-world target and
gain arrays, so a whole control period is device work only. On CUDA the steps are captured into a graph once and
replayed (kernel launch overhead dominates small worlds otherwise). MuJoCo Warp computes in float32, the CPU backend
in float64: tests/test_sim_parity.py bounds the difference.
"""

from __future__ import annotations

import mujoco
import mujoco_warp as mjw
import numpy as np
import warp as wp

from umi_sim.backend import Backend
from umi_sim.model import FREE_QPOS, FREE_QVEL, RobotModel
from umi_sim.pd import PdTargets

wp.config.quiet = True  # no start-up banner
wp.config.log_level = wp.LOG_WARNING  # no line per kernel module loaded

# Per-world contact and constraint capacity: 4 feet with condim 3 (pyramidal: 4 rows each), a few more contacts
# when something else touches, joint limits and friction loss rows (one per joint). Sized with room to spare.
NCONMAX_PER_WORLD = 24
NJMAX_PER_WORLD = 160


@wp.kernel
def _pd_kernel(
    qpos: wp.array2d(dtype=float),
    qvel: wp.array2d(dtype=float),
    q_target: wp.array2d(dtype=float),
    dq_target: wp.array2d(dtype=float),
    kp: wp.array2d(dtype=float),
    kd: wp.array2d(dtype=float),
    torque_limit: wp.array(dtype=float),
    ctrl: wp.array2d(dtype=float),
):
    world, j = wp.tid()
    tau = kp[world, j] * (q_target[world, j] - qpos[world, 7 + j]) + kd[world, j] * (
        dq_target[world, j] - qvel[world, 6 + j]
    )
    ctrl[world, j] = wp.clamp(tau, -torque_limit[j], torque_limit[j])


class WarpGraph:
    """``fn`` (Warp launches on ``device`` only) run as a graph: a CUDA graph on a GPU; on the CPU, Warp replays the
    recorded launches in C++ rather than each from Python. Every call runs ``fn`` once: the first launches its
    kernels one by one (compiling them, outside any capture), the second records them (recording executes
    nothing) and launches the graph, the later ones launch it. What ``fn`` reads and writes must stay in the same
    storage."""

    def __init__(self, fn, device: wp.context.Device):
        self.fn, self.device = fn, device
        self.graph, self._compiled = None, False

    def __call__(self) -> None:
        with wp.ScopedDevice(self.device):
            if self.graph is None and not self._compiled:
                self.fn()
                self._compiled = True
                return
            if self.graph is None:
                with wp.ScopedCapture() as capture:
                    self.fn()
                self.graph = capture.graph
            wp.capture_launch(self.graph)


class WarpBackend(Backend):
    name = "warp"

    def __init__(self, model: RobotModel, n_robots: int = 1, device: str | None = None):
        super().__init__(model, n_robots)
        assert FREE_QPOS == 7 and FREE_QVEL == 6  # the kernel's offsets
        self.device = wp.get_device(device) if device else wp.get_device()
        self.mj = model.mj
        n, nj = n_robots, self.spec.n_joints
        with wp.ScopedDevice(self.device):
            # Per-world copies of the fields perturbations change (payload mass, friction).
            self.m = mjw.put_model(self.mj, batch_sizes={"body_mass": n, "geom_friction": n})
            self._mjd = mujoco.MjData(self.mj)
            self.d = mjw.put_data(self.mj, self._home_data(), nworld=n, nconmax=NCONMAX_PER_WORLD,
                                  njmax=NJMAX_PER_WORLD)
            self._q_target = wp.zeros((n, nj), dtype=float)
            self._dq_target = wp.zeros((n, nj), dtype=float)
            self._kp = wp.zeros((n, nj), dtype=float)
            self._kd = wp.zeros((n, nj), dtype=float)
            self._torque_limit = wp.array(self.spec.array("torque_limit_nm").astype(np.float32))
            # step1 clears acceleration-stage sensors (MuJoCo's does not): keep step2's values for reading.
            self._sensordata_step2 = wp.zeros_like(self.d.sensordata)
        # Host mirrors of the targets: set_targets writes a row, the next step uploads all in one copy each.
        hold = PdTargets.hold(self.spec)
        self._host_targets = {
            "q": np.tile(hold.q_rad, (n, 1)), "dq": np.tile(hold.dq_radps, (n, 1)),
            "kp": np.tile(hold.kp, (n, 1)), "kd": np.tile(hold.kd, (n, 1)),
        }
        self._targets_dirty = True
        self._graph = WarpGraph(self._one_step, self.device)  # a step, as the service steps: one at a time
        self._rows_cache: tuple[int, dict[str, np.ndarray]] | None = None
        self.reset()

    def _home_data(self) -> mujoco.MjData:
        mujoco.mj_resetDataKeyframe(self.mj, self._mjd, self.mj.key(self.spec.home_keyframe).id)
        mujoco.mj_forward(self.mj, self._mjd)
        return self._mjd

    def reset(self) -> None:
        home = self._home_data()
        n = self.n_robots
        self.d.qpos.assign(np.tile(home.qpos, (n, 1)).astype(np.float32))
        self.d.qvel.assign(np.tile(home.qvel, (n, 1)).astype(np.float32))
        self.d.time.assign(np.zeros(n, dtype=np.float32))
        hold = PdTargets.hold(self.spec)
        for robot in range(n):
            self.set_targets(robot, hold)
        with wp.ScopedDevice(self.device):
            mjw.forward(self.m, self.d)
            wp.copy(self._sensordata_step2, self.d.sensordata)
        self.step_count = 0
        self._rows_cache = None

    def _restart_clock(self) -> None:
        self.d.time.assign(np.zeros(self.n_robots, dtype=np.float32))
        self._rows_cache = None

    def set_targets(self, robot: int, targets: PdTargets) -> None:
        h = self._host_targets
        h["q"][robot], h["dq"][robot], h["kp"][robot], h["kd"][robot] = (
            targets.q_rad, targets.dq_radps, targets.kp, targets.kd)
        self._targets_dirty = True

    def _upload_targets(self) -> None:
        h = self._host_targets
        for arr, key in ((self._q_target, "q"), (self._dq_target, "dq"), (self._kp, "kp"), (self._kd, "kd")):
            arr.assign(h[key].astype(np.float32))
        self._targets_dirty = False

    def _one_step(self) -> None:
        wp.launch(_pd_kernel, dim=(self.n_robots, self.spec.n_joints),
                  inputs=[self.d.qpos, self.d.qvel, self._q_target, self._dq_target, self._kp, self._kd,
                          self._torque_limit],
                  outputs=[self.d.ctrl])
        mjw.step2(self.m, self.d)
        wp.copy(self._sensordata_step2, self.d.sensordata)
        mjw.step1(self.m, self.d)

    def step(self, n_steps: int = 1) -> None:
        if self._targets_dirty:
            self._upload_targets()
        for _ in range(n_steps):
            self._graph()
        self.step_count += n_steps
        self._rows_cache = None

    def host_arrays(self) -> dict[str, np.ndarray]:
        """All worlds' arrays on the host (one device copy per array, cached until the next step)."""
        if self._rows_cache is None:
            wp.synchronize_device(self.device)
            d = self.d
            sensordata = np.where(self.model.acc_stage_mask, self._sensordata_step2.numpy(), d.sensordata.numpy())
            rows = {
                "qpos": d.qpos.numpy().astype(np.float64), "qvel": d.qvel.numpy().astype(np.float64),
                "ctrl": d.ctrl.numpy().astype(np.float64), "sensordata": sensordata.astype(np.float64),
                "site_xpos": d.site_xpos.numpy().astype(np.float64),
                "site_xmat": d.site_xmat.numpy().astype(np.float64), "time": d.time.numpy().astype(np.float64),
            }
            self._rows_cache = (self.step_count, rows)
        return self._rows_cache[1]

    def _host_rows(self, robot: int) -> dict[str, np.ndarray]:
        return {k: v[robot] for k, v in self.host_arrays().items()}

    def _write_qpos_qvel(self, robot: int, qpos: np.ndarray, qvel: np.ndarray) -> None:
        rows = self.host_arrays()
        all_qpos, all_qvel = rows["qpos"].copy(), rows["qvel"].copy()
        all_qpos[robot], all_qvel[robot] = qpos, qvel
        self.d.qpos.assign(all_qpos.astype(np.float32))
        self.d.qvel.assign(all_qvel.astype(np.float32))
        with wp.ScopedDevice(self.device):
            mjw.step1(self.m, self.d)
        self._rows_cache = None

    def _set_body_mass(self, robot: int, body_id: int, mass_kg: float) -> None:
        mass = self.m.body_mass.numpy()
        mass[robot, body_id] = mass_kg
        self.m.body_mass.assign(mass)

    def _set_sliding_friction(self, robot: int, geom_ids: np.ndarray, sliding: float) -> None:
        friction = self.m.geom_friction.numpy()
        friction[robot, geom_ids, 0] = sliding
        self.m.geom_friction.assign(friction)
