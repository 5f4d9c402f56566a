"""Real trajectory formats into trajectory sets.

- The official UMI-on-Legs pickle (``mani-centric-wbc``'s training input): a pickled list of dicts
  {"ee_pos": (T, 3), "ee_axis_angle": (T, 3)[, "gripper_width"]} at 200 Hz, already in the task frame. Pickle is
  the official format, so reading it is fine, but unpickling can execute code from the file: we load it with an
  Unpickler that resolves only numpy's array-rebuilding globals and refuses anything else; still, import only
  files you trust.
- UMI's ``dataset.zarr.zip`` (a zarr v2 replay buffer in a ZipStore): TCP poses in the table (ArUco tag) frame at
  the GoPro's 59.94 fps, converted as the official pipeline (preprocess_umi_trajs.py) converts UMI's data.
"""

from __future__ import annotations

import math
import pickle
from pathlib import Path
from typing import Any

import numpy as np

from umi_traj.replay_buffer import UMI_FPS, ReplayBufferError, episode_bounds, open_replay_buffer
from umi_traj.rotations import make_sign_continuous, quat_from_axis_angle, quat_from_rotvec, quat_mul
from umi_traj.trajset import DEFAULT_RATE_HZ, TrajectoryFormatError, TrajectorySet, default_meta, resample

OFFICIAL_RATE_HZ = 200.0  # the official pickles carry no usable time: their samples are at the physics rate
# Official: the UMI table frame is turned -90 deg about z (euler XYZ (0, 0, -pi/2)) so that the demonstrator's
# forward (+y of the tag frame) becomes the robot's forward (+x of the task frame).
UMI_TO_TASK_YAW_RAD = -math.pi / 2

# What an array-only pickle needs (numpy 1.x and 2.x names, pickle protocols 2-5); nothing that runs code.
_SAFE_GLOBALS = {
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy.core.numeric", "_frombuffer"),
    ("numpy._core.numeric", "_frombuffer"),
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("_codecs", "encode"),  # protocol 2 writes array bytes through it
}


class TrajectoryImportError(ValueError):
    """A file that cannot be imported; the message is one sentence naming the file and the problem."""


class _ArrayOnlyUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in _SAFE_GLOBALS:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"refused to load {module}.{name}: only numpy arrays, lists and dicts are allowed")


def detect_format(path: Path) -> str:
    name = path.name.lower()
    if name.endswith((".pkl", ".pickle")):
        return "umi-on-legs"
    if name.endswith((".zarr.zip", ".zip", ".zarr")) or (path.is_dir() and (path / ".zgroup").exists()):
        return "umi-zarr"
    raise TrajectoryImportError(
        f"{path}: cannot tell the format from the name: pass --format umi-on-legs (pickle) or umi-zarr"
    )


def import_file(path: str | Path, fmt: str = "auto", kind: str | None = None, **options: Any) -> TrajectorySet:
    path = Path(path)
    if not path.exists():
        raise TrajectoryImportError(f"{path}: no such file")
    fmt = detect_format(path) if fmt == "auto" else fmt
    if fmt == "umi-on-legs":
        return import_umi_on_legs_pickle(path, kind=kind or "umi_on_legs")
    if fmt == "umi-zarr":
        return import_umi_zarr(path, kind=kind or "umi", **options)
    raise TrajectoryImportError(f"unknown import format {fmt!r}: use auto, umi-on-legs or umi-zarr")


# -- official UMI-on-Legs pickle ---------------------------------------------------------------------------------
def import_umi_on_legs_pickle(path: str | Path, kind: str = "umi_on_legs") -> TrajectorySet:
    """Each entry: position as it is (already task frame, 200 Hz), start xy moved to (0, 0) (a no-op for files the
    official preprocessing wrote), rotation vector -> quaternion, gripper width (T,), (T, 1) or the official
    generators' (T, 3) zeros (first column), absent -> 0. The files' "t" arrays are ignored: they are one sample
    longer than the poses in the official generators; time is i / 200 s."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            episodes = _ArrayOnlyUnpickler(f).load()
    except (pickle.UnpicklingError, EOFError, AttributeError, ImportError, IndexError, TypeError, ValueError) as exc:
        raise TrajectoryImportError(f"{path} is not a readable UMI-on-Legs pickle ({exc})") from None
    if not isinstance(episodes, list | tuple) or not episodes:
        raise TrajectoryImportError(
            f"{path}: expected a non-empty list of dicts with ee_pos and ee_axis_angle, got {type(episodes).__name__}"
        )
    trajectories = []
    for k, ep in enumerate(episodes):
        if not isinstance(ep, dict) or "ee_pos" not in ep or "ee_axis_angle" not in ep:
            raise TrajectoryImportError(f"{path}: entry {k} is not a dict with ee_pos and ee_axis_angle")
        pos = np.asarray(ep["ee_pos"], dtype=np.float64)
        rotvec = np.asarray(ep["ee_axis_angle"], dtype=np.float64)
        n = len(pos)
        if pos.ndim != 2 or pos.shape[1] != 3 or rotvec.shape != (n, 3) or n == 0:
            raise TrajectoryImportError(
                f"{path}: entry {k} has ee_pos {pos.shape} and ee_axis_angle {rotvec.shape}, expected (T, 3) each"
            )
        width = _gripper_column(ep.get("gripper_width"), n, f"{path}: entry {k}")
        pos = pos.copy()
        pos[:, :2] -= pos[0, :2]
        trajectories.append((np.arange(n) / OFFICIAL_RATE_HZ, pos, quat_from_rotvec(rotvec), width))
    meta = default_meta(kind, f"umi traj import (UMI-on-Legs pickle {path.name})", OFFICIAL_RATE_HZ,
                        importer={"format": "umi-on-legs", "file": path.name})
    return _finish(trajectories, meta, path)


def _gripper_column(raw: Any, n: int, where: str) -> np.ndarray:
    if raw is None:
        return np.zeros(n)
    w = np.asarray(raw, dtype=np.float64)
    if w.shape in ((n,), (n, 1)):
        w = w.reshape(n)
    elif w.ndim == 2 and w.shape[0] == n:
        w = w[:, 0]  # the official random/pushing generators store zeros_like(ee_pos)
    else:
        raise TrajectoryImportError(f"{where} has gripper_width of shape {w.shape}, expected ({n},)")
    return np.clip(w, 0.0, None)


# -- UMI dataset.zarr.zip ---------------------------------------------------------------------------------------
def import_umi_zarr(
    path: str | Path,
    kind: str = "umi",
    gripper: int = 0,
    fps: float = UMI_FPS,
    rate_hz: float = DEFAULT_RATE_HZ,
) -> TrajectorySet:
    """Each episode of gripper ``gripper``: frame i at i / fps; poses turned -90 deg about the world z (position
    and orientation: R_task = Rz(-90 deg) R_table, so the TCP frame itself, UMI's convention as our robot's tcp
    site, is unchanged); resampled to ``rate_hz`` (linear position and width, slerp orientation); start xy moved
    to (0, 0); z kept (the height above the tag's plane, taken as height above the floor as the official code
    does); gripper width clipped at 0."""
    path = Path(path)
    try:
        with open_replay_buffer(path) as root:
            episodes, columns = _read_replay_buffer(root, path, gripper)
    except ReplayBufferError as exc:
        raise TrajectoryImportError(str(exc)) from None
    pos_all, rotvec_all, width_all = columns
    q_yaw = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), UMI_TO_TASK_YAW_RAD)
    c, s = math.cos(UMI_TO_TASK_YAW_RAD), math.sin(UMI_TO_TASK_YAW_RAD)
    rot_z = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    trajectories = []
    for lo, hi in episodes:
        n = hi - lo
        t_in = np.arange(n) / fps
        pos = pos_all[lo:hi] @ rot_z.T
        quat = make_sign_continuous(quat_mul(q_yaw, quat_from_rotvec(rotvec_all[lo:hi])))
        t_out = np.arange(int(math.floor(t_in[-1] * rate_hz + 1e-6)) + 1) / rate_hz
        s_out = resample(t_in, pos, quat, width_all[lo:hi], t_out)
        p = s_out.pos_m.copy()
        p[:, :2] -= p[0, :2]
        trajectories.append((t_out, p, s_out.quat_wxyz, np.clip(s_out.gripper_width_m, 0.0, None)))
    meta = default_meta(kind, f"umi traj import (UMI dataset {path.name}, robot{gripper})", rate_hz,
                        importer={"format": "umi-zarr", "file": path.name, "gripper": gripper, "fps": fps,
                                  "yaw_about_z_rad": UMI_TO_TASK_YAW_RAD})
    return _finish(trajectories, meta, path)


def _read_replay_buffer(root: Any, path: Path, gripper: int) -> tuple[list[tuple[int, int]], tuple[np.ndarray, ...]]:
    episodes = episode_bounds(root, path)
    total = episodes[-1][1]
    data = root["data"]
    keys = {f: f"robot{gripper}_{f}" for f in ("eef_pos", "eef_rot_axis_angle", "gripper_width")}
    for key in keys.values():
        if key not in data:
            have = sorted(k for k in data.array_keys() if k.startswith("robot"))
            raise TrajectoryImportError(f"{path}: no data/{key} (gripper {gripper}); it has {', '.join(have)}")
    pos = np.asarray(data[keys["eef_pos"]][:], dtype=np.float64)
    rotvec = np.asarray(data[keys["eef_rot_axis_angle"]][:], dtype=np.float64)
    width = np.asarray(data[keys["gripper_width"]][:], dtype=np.float64).reshape(total, -1)[:, 0]
    if pos.shape != (total, 3) or rotvec.shape != (total, 3):
        raise TrajectoryImportError(
            f"{path}: {keys['eef_pos']} {pos.shape} and {keys['eef_rot_axis_angle']} {rotvec.shape} must be "
            f"({total}, 3)"
        )
    return episodes, (pos, rotvec, width)


def _finish(trajectories: list, meta: dict[str, Any], path: Path) -> TrajectorySet:
    try:
        ts = TrajectorySet.from_trajectories(trajectories, meta)
        ts.validate(str(path))
    except TrajectoryFormatError as exc:
        raise TrajectoryImportError(str(exc)) from None
    return ts
