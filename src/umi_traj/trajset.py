"""The trajectory-set file: many end-effector (TCP) trajectories in one ``.npz``, ragged, no pickle.

Layout (docs/trajectories.md is the reference): rows are samples, ``starts`` (K+1 offsets) cuts them into K
trajectories; ``meta_json`` is a 0-d unicode array holding a JSON object (format name and version, kind, source,
sample rate, frame, generator parameters, seed, per-trajectory notes).

Frame: the task frame of the official training. z up, z = height above the floor; x, y relative to each
trajectory's own start (every trajectory starts at xy (0, 0)); the training env puts the robot base 0.5 m behind
(-x) that origin. Orientation: the TCP frame (UMI convention, z out of the gripper) in that frame, unit
quaternion w, x, y, z, sign-continuous along each trajectory.
"""

from __future__ import annotations

import copy
import json
import math
import zipfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from umi_traj.rotations import make_sign_continuous, quat_conj, quat_mul, quat_normalize, quat_slerp

if TYPE_CHECKING:
    from umi_traj.packed import PackedTrajectories

FORMAT_NAME = "umi_traj.trajectory_set"
FORMAT_VERSION = 1
DEFAULT_RATE_HZ = 200.0  # the physics rate of the training (dt 5 ms)
# Where the training env puts the robot base relative to a trajectory's origin (official: (-0.5, 0, 0.3) m).
ROBOT_BASE_START_M = (-0.5, 0.0, 0.3)
TASK_FRAME = {
    "name": "task",
    "axes": "x forward, y left, z up (gravity-aligned)",
    "origin": "x, y: the trajectory's first sample; z: the floor",
    "robot_base_start_m": list(ROBOT_BASE_START_M),
    "orientation": "TCP frame (UMI convention: z out of the gripper, x right, y down) in the task frame",
}

ARRAY_FIELDS = ("time_s", "pos_m", "quat_wxyz", "gripper_width_m", "starts")
REQUIRED_META = ("format", "version", "kind", "source", "sample_rate_hz", "frame")
# float32 storage: 0.1 um at 1 m, 1e-7 rad; half the file of float64. Time stays float64 (exact sample times).
POSE_DTYPE = np.float32
QUAT_NORM_TOL = 1e-5  # float32 storage rounds a unit quaternion's norm by ~1e-7
START_XY_TOL_M = 1e-6


class TrajectoryFormatError(ValueError):
    """A trajectory-set file (or array set) that breaks the format; the message is one sentence."""


class PoseSample(NamedTuple):
    pos_m: np.ndarray  # (..., 3)
    quat_wxyz: np.ndarray  # (..., 4)
    gripper_width_m: np.ndarray  # (...)


@dataclass(frozen=True)
class Trajectory:
    """One trajectory of a set: views into the set's arrays (do not write to them)."""

    index: int
    time_s: np.ndarray
    pos_m: np.ndarray
    quat_wxyz: np.ndarray
    gripper_width_m: np.ndarray
    info: dict[str, Any]

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1])

    def __len__(self) -> int:
        return len(self.time_s)


def default_meta(kind: str, source: str, sample_rate_hz: float = DEFAULT_RATE_HZ, **extra: Any) -> dict[str, Any]:
    meta = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "kind": kind,
        "source": source,
        "sample_rate_hz": float(sample_rate_hz),
        "frame": copy.deepcopy(TASK_FRAME),
    }
    meta.update(extra)
    return meta


@dataclass(eq=False)
class TrajectorySet:
    """K trajectories in ragged arrays. Construct with ``from_trajectories`` or ``load``; ``validate`` checks the
    format's invariants (``load`` and ``save`` call it). Treat the arrays as read-only: ``sample`` caches a
    search key built from them."""

    time_s: np.ndarray  # (N,) float64, each trajectory from 0, strictly increasing
    pos_m: np.ndarray  # (N, 3)
    quat_wxyz: np.ndarray  # (N, 4)
    gripper_width_m: np.ndarray  # (N,)
    starts: np.ndarray  # (K+1,) int64
    meta: dict[str, Any] = field(default_factory=dict)
    _search_key: np.ndarray | None = field(default=None, init=False, repr=False)

    # -- construction -----------------------------------------------------------------------------------------
    @classmethod
    def from_trajectories(
        cls,
        trajectories: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
        meta: dict[str, Any],
    ) -> TrajectorySet:
        """From (time_s, pos_m, quat_wxyz, gripper_width_m) tuples; quaternions are normalised and made
        sign-continuous here, positions are taken as they are (already relative to the start)."""
        if not trajectories:
            raise TrajectoryFormatError("a trajectory set needs at least one trajectory, got none")
        lengths = [len(t[0]) for t in trajectories]
        starts = np.concatenate(([0], np.cumsum(lengths))).astype(np.int64)
        quat = make_sign_continuous(quat_normalize(np.concatenate([t[2] for t in trajectories])), starts)
        return cls(
            time_s=np.concatenate([np.asarray(t[0], dtype=np.float64) for t in trajectories]),
            pos_m=np.concatenate([np.asarray(t[1], dtype=np.float64) for t in trajectories]),
            quat_wxyz=quat,
            gripper_width_m=np.concatenate([np.asarray(t[3], dtype=np.float64) for t in trajectories]),
            starts=starts,
            meta=meta,
        )

    def __post_init__(self) -> None:
        # One in-memory dtype per field, the stored one, so that save -> load is bit-exact.
        self.time_s = np.ascontiguousarray(self.time_s, dtype=np.float64)
        self.pos_m = np.ascontiguousarray(self.pos_m, dtype=POSE_DTYPE)
        self.quat_wxyz = np.ascontiguousarray(self.quat_wxyz, dtype=POSE_DTYPE)
        self.gripper_width_m = np.ascontiguousarray(self.gripper_width_m, dtype=POSE_DTYPE)
        self.starts = np.ascontiguousarray(self.starts, dtype=np.int64)

    @classmethod
    def concatenate(cls, sets: Sequence[TrajectorySet], meta: dict[str, Any] | None = None) -> TrajectorySet:
        """One set of several (e.g. a training mixture); per-trajectory kinds survive in meta["trajectories"]."""
        if not sets:
            raise TrajectoryFormatError("concatenate needs at least one trajectory set")
        rates = {s.sample_rate_hz for s in sets}
        if len(rates) != 1:
            raise TrajectoryFormatError(f"cannot concatenate sets of different sample rates {sorted(rates)} Hz")
        offsets = np.cumsum([0] + [len(s.time_s) for s in sets])
        shifted = [s.starts[1:] + o for s, o in zip(sets, offsets[:-1], strict=True)]
        starts = np.concatenate([sets[0].starts[:1], *shifted])
        merged = meta or default_meta("mixed", "concatenation", rates.pop())
        merged["trajectories"] = [s.info(k) for s in sets for k in range(len(s))]
        return cls(
            time_s=np.concatenate([s.time_s for s in sets]),
            pos_m=np.concatenate([s.pos_m for s in sets]),
            quat_wxyz=np.concatenate([s.quat_wxyz for s in sets]),
            gripper_width_m=np.concatenate([s.gripper_width_m for s in sets]),
            starts=starts,
            meta=merged,
        )

    # -- access -----------------------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.starts) - 1

    def __getitem__(self, k: int) -> Trajectory:
        if not -len(self) <= k < len(self):
            raise IndexError(f"trajectory {k} out of range: the set has {len(self)}")
        k %= len(self)
        sl = slice(int(self.starts[k]), int(self.starts[k + 1]))
        return Trajectory(k, self.time_s[sl], self.pos_m[sl], self.quat_wxyz[sl], self.gripper_width_m[sl],
                          self.info(k))

    def __iter__(self) -> Iterator[Trajectory]:
        for k in range(len(self)):
            yield self[k]

    @property
    def kind(self) -> str:
        return str(self.meta.get("kind", "unknown"))

    @property
    def sample_rate_hz(self) -> float:
        return float(self.meta.get("sample_rate_hz", DEFAULT_RATE_HZ))

    @property
    def lengths(self) -> np.ndarray:
        return np.diff(self.starts)

    @property
    def durations_s(self) -> np.ndarray:
        return self.time_s[self.starts[1:] - 1]

    def info(self, k: int) -> dict[str, Any]:
        """Per-trajectory notes (kind, events, drawn parameters); at least {"kind": ...}."""
        per = self.meta.get("trajectories")
        entry = dict(per[k]) if per else {}
        entry.setdefault("kind", self.kind)
        return entry

    # -- interpolation ----------------------------------------------------------------------------------------
    def sample(self, k: np.ndarray | int, t_s: np.ndarray | float) -> PoseSample:
        """Poses of trajectories k at times t_s (broadcast together; any shape): linear in position and gripper
        width, slerp in orientation, clamped to each trajectory's first and last sample. Exact at the samples."""
        k_arr, t_arr = np.broadcast_arrays(np.asarray(k, dtype=np.int64), np.asarray(t_s, dtype=np.float64))
        if k_arr.size and (k_arr.min() < 0 or k_arr.max() >= len(self)):
            raise IndexError(f"trajectory index out of range [0, {len(self)})")
        first = self.starts[k_arr]
        last = self.starts[k_arr + 1] - 1
        t = np.clip(t_arr, 0.0, self.time_s[last])
        # One sorted key over the whole set (trajectory offsets + time): a single searchsorted for all queries.
        key = self._key()
        offsets = self._offsets()
        i = np.searchsorted(key, t + offsets[k_arr], side="right") - 1
        i = np.clip(i, first, np.maximum(last - 1, first))
        j = np.minimum(i + 1, last)
        dt = self.time_s[j] - self.time_s[i]
        alpha = np.where(dt > 0.0, (t - self.time_s[i]) / np.where(dt > 0.0, dt, 1.0), 0.0)
        return _blend(self.pos_m, self.quat_wxyz, self.gripper_width_m, i, j, np.clip(alpha, 0.0, 1.0))

    def _offsets(self) -> np.ndarray:
        # Each trajectory's times shifted past the previous one's end (+1 s gap): the key is globally sorted.
        return np.concatenate(([0.0], np.cumsum(self.durations_s + 1.0)[:-1]))

    def _key(self) -> np.ndarray:
        if self._search_key is None:
            self._search_key = self.time_s + np.repeat(self._offsets(), self.lengths)
        return self._search_key

    # -- torch ------------------------------------------------------------------------------------------------
    def pack_torch(self, device: Any = "cpu", dtype: Any = None, rate_hz: float | None = None) -> PackedTrajectories:
        """Padded tensors (K, T_max, ...) on ``device`` for batched lookup by (env, time); see umi_traj.packed."""
        from umi_traj.packed import pack

        return pack(self, device=device, dtype=dtype, rate_hz=rate_hz)

    # -- files ------------------------------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        path = Path(path)
        self.validate(str(path))
        path.parent.mkdir(parents=True, exist_ok=True)
        # np.savez appends .npz to a name without it; write exactly the name asked for.
        with open(path, "wb") as f:
            np.savez_compressed(
                f,
                time_s=self.time_s,
                pos_m=self.pos_m,
                quat_wxyz=self.quat_wxyz,
                gripper_width_m=self.gripper_width_m,
                starts=self.starts,
                meta_json=np.array(json.dumps(self.meta)),
            )
        return path

    @classmethod
    def load(cls, path: str | Path) -> TrajectorySet:
        path = Path(path)
        name = str(path)
        if not path.is_file():
            raise TrajectoryFormatError(f"{name}: no such file")
        if not zipfile.is_zipfile(path):
            # Checked first: np.load would try to unpickle anything that is neither .npz nor .npy.
            raise TrajectoryFormatError(f"{name} cannot be read as a .npz archive (it is not a zip of .npy arrays)")
        try:
            with np.load(path, allow_pickle=False) as npz:
                missing = [f for f in (*ARRAY_FIELDS, "meta_json") if f not in npz.files]
                if missing:
                    raise TrajectoryFormatError(
                        f"{name} is not a trajectory set: it lacks {', '.join(missing)} (it has {', '.join(npz.files)})"
                    )
                arrays = {f: npz[f] for f in (*ARRAY_FIELDS, "meta_json")}
        except TrajectoryFormatError:
            raise
        except ValueError as exc:
            if "allow_pickle" in str(exc):
                raise TrajectoryFormatError(
                    f"{name} holds a pickled (object) array, which this format never uses"
                ) from None
            raise TrajectoryFormatError(f"{name} cannot be read as a .npz archive ({exc})") from None
        except (OSError, zipfile.BadZipFile, EOFError) as exc:
            raise TrajectoryFormatError(f"{name} cannot be read as a .npz archive ({exc})") from None
        meta = _parse_meta(arrays.pop("meta_json"), name)
        _check_dtypes(arrays, name)
        ts = cls(meta=meta, **arrays)
        ts.validate(name)
        return ts

    def validate(self, name: str = "trajectory set") -> None:
        """Raise TrajectoryFormatError (one sentence naming ``name`` and the problem) if the set breaks the format."""
        _validate_meta(self.meta, name)
        n = self.time_s.shape[0] if self.time_s.ndim == 1 else -1
        shapes = {"time_s": (n,), "pos_m": (n, 3), "quat_wxyz": (n, 4), "gripper_width_m": (n,)}
        for f, want in shapes.items():
            got = getattr(self, f).shape
            if got != want or n < 0:
                spec = {"time_s": "(N,)", "pos_m": "(N, 3)", "quat_wxyz": "(N, 4)", "gripper_width_m": "(N,)"}[f]
                raise TrajectoryFormatError(
                    f"{name}: {f} has shape {got}, expected {spec}" + (f" with N = {n}" if n >= 0 else "")
                )
        starts = self.starts
        if starts.ndim != 1 or len(starts) < 2:
            raise TrajectoryFormatError(f"{name}: starts has shape {starts.shape}, expected (K+1,) with K >= 1")
        if starts[0] != 0 or starts[-1] != n or np.any(np.diff(starts) < 1):
            raise TrajectoryFormatError(
                f"{name}: starts must begin at 0, end at N = {n} and increase strictly (no empty trajectory), "
                f"got {_short(starts)}"
            )
        per = self.meta.get("trajectories")
        if per is not None and (not isinstance(per, list) or len(per) != len(self)):
            got = len(per) if isinstance(per, list) else type(per).__name__
            raise TrajectoryFormatError(
                f"{name}: meta 'trajectories' must be a list of {len(self)} entries (one per trajectory), got {got}"
            )
        for f in ("time_s", "pos_m", "quat_wxyz", "gripper_width_m"):
            arr = getattr(self, f)
            bad = ~np.isfinite(arr.reshape(n, -1)).all(axis=1)
            if bad.any():
                row = int(np.argmax(bad))
                raise TrajectoryFormatError(f"{name}: {f} has a non-finite value (NaN or inf) at {self._where(row)}")
        t0 = self.time_s[starts[:-1]]
        if np.any(t0 != 0.0):
            k = int(np.argmax(t0 != 0.0))
            raise TrajectoryFormatError(f"{name}: trajectory {k} starts at t = {t0[k]:g} s, not 0")
        dt = np.diff(self.time_s)
        inside = np.ones(max(n - 1, 0), dtype=bool)
        inside[starts[1:-1] - 1] = False  # the step from one trajectory's end to the next one's start
        bad = inside & (dt <= 0.0)
        if bad.any():
            row = int(np.argmax(bad)) + 1
            raise TrajectoryFormatError(
                f"{name}: time_s is not strictly increasing at {self._where(row)} "
                f"({self.time_s[row]:.6f} s after {self.time_s[row - 1]:.6f} s)"
            )
        norm = np.linalg.norm(self.quat_wxyz.astype(np.float64), axis=1)
        bad = np.abs(norm - 1.0) > QUAT_NORM_TOL
        if bad.any():
            row = int(np.argmax(bad))
            raise TrajectoryFormatError(
                f"{name}: quat_wxyz at {self._where(row)} has norm {norm[row]:.6f}, not 1 (within {QUAT_NORM_TOL:g})"
            )
        dot = np.sum(self.quat_wxyz[1:].astype(np.float64) * self.quat_wxyz[:-1], axis=1)
        bad = inside & (dot < 0.0)
        if bad.any():
            row = int(np.argmax(bad)) + 1
            raise TrajectoryFormatError(
                f"{name}: quat_wxyz flips sign at {self._where(row)} (dot {dot[row - 1]:.3f} with the previous "
                "sample); quaternions must be sign-continuous (umi_traj.rotations.make_sign_continuous)"
            )
        xy0 = self.pos_m[starts[:-1], :2].astype(np.float64)
        bad = np.abs(xy0).max(axis=1) > START_XY_TOL_M
        if bad.any():
            k = int(np.argmax(bad))
            raise TrajectoryFormatError(
                f"{name}: trajectory {k} starts at xy ({xy0[k, 0]:.4f}, {xy0[k, 1]:.4f}) m, not (0, 0): positions "
                "are relative to each trajectory's start"
            )
        if np.any(self.gripper_width_m < 0.0):
            row = int(np.argmax(self.gripper_width_m < 0.0))
            raise TrajectoryFormatError(
                f"{name}: gripper_width_m is negative ({self.gripper_width_m[row]:.4f} m) at {self._where(row)}"
            )

    def _where(self, row: int) -> str:
        k = int(np.searchsorted(self.starts, row, side="right") - 1)
        return f"row {row} (trajectory {k}, t = {self.time_s[row]:.3f} s)"


def _blend(pos: np.ndarray, quat: np.ndarray, width: np.ndarray, i: np.ndarray, j: np.ndarray,
           alpha: np.ndarray) -> PoseSample:
    """Rows i and j mixed by alpha: linear in position and width, slerp in orientation (exact at 0 and 1)."""
    a = alpha[..., None]
    p = (1.0 - a) * pos[i].astype(np.float64) + a * pos[j].astype(np.float64)  # this form is exact at 0 and 1
    q = quat_slerp(quat[i], quat[j], alpha)
    w = (1.0 - alpha) * width[i].astype(np.float64) + alpha * width[j].astype(np.float64)
    return PoseSample(p, q, w)


def resample(time_s: np.ndarray, pos_m: np.ndarray, quat_wxyz: np.ndarray, gripper_width_m: np.ndarray,
             new_time_s: np.ndarray) -> PoseSample:
    """One trajectory at new times (clamped to its span), interpolated as ``TrajectorySet.sample`` does."""
    time_s = np.asarray(time_s, dtype=np.float64)
    t = np.clip(np.asarray(new_time_s, dtype=np.float64), time_s[0], time_s[-1])
    last = len(time_s) - 1
    i = np.clip(np.searchsorted(time_s, t, side="right") - 1, 0, max(last - 1, 0))
    j = np.minimum(i + 1, last)
    dt = time_s[j] - time_s[i]
    alpha = np.where(dt > 0.0, (t - time_s[i]) / np.where(dt > 0.0, dt, 1.0), 0.0)
    return _blend(np.asarray(pos_m), np.asarray(quat_wxyz), np.asarray(gripper_width_m), i, j,
                  np.clip(alpha, 0.0, 1.0))


class Anchor(NamedTuple):
    """A trajectory played from a TCP pose, as the replay policy plays it in the loop and the simulated
    demonstrations are rendered: its displacements and its rotations, both in the task frame, applied to that
    pose (p(t) = p_tcp + traj_p(t) - traj_p(0), q(t) = traj_q(t) traj_q(0)^-1 q_tcp), so "up" in the trajectory
    stays up (a toss still goes up, whatever way the gripper points; no yaw is re-aimed)."""

    offset_m: np.ndarray
    rotation_wxyz: np.ndarray

    @classmethod
    def at(cls, tcp_pos_m, tcp_quat_wxyz, start_pos_m, start_quat_wxyz) -> Anchor:
        """The anchor that plays a trajectory starting at (start_pos_m, start_quat_wxyz) from the TCP's pose."""
        start_q = np.asarray(start_quat_wxyz, dtype=float)
        return cls(np.asarray(tcp_pos_m, dtype=float) - start_pos_m,
                   quat_mul(quat_conj(start_q), np.asarray(tcp_quat_wxyz, dtype=float)))

    def apply(self, pos_m: np.ndarray, quat_wxyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The trajectory's poses (..., 3) and (..., 4) as played from the anchor's TCP pose."""
        return pos_m + self.offset_m, quat_mul(quat_wxyz, np.broadcast_to(self.rotation_wxyz, np.shape(quat_wxyz)))


def _short(a: np.ndarray, n: int = 6) -> str:
    items = ", ".join(str(int(v)) for v in a[:n])
    return f"[{items}{', ...' if len(a) > n else ''}]"


def _parse_meta(arr: np.ndarray, name: str) -> dict[str, Any]:
    if arr.shape != () or arr.dtype.kind != "U":
        raise TrajectoryFormatError(
            f"{name}: meta_json must be a 0-d unicode array holding JSON, got dtype {arr.dtype} shape {arr.shape}"
        )
    try:
        meta = json.loads(str(arr[()]))
    except json.JSONDecodeError as exc:
        raise TrajectoryFormatError(f"{name}: meta_json is not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise TrajectoryFormatError(f"{name}: meta_json must hold a JSON object, got {type(meta).__name__}")
    return meta


def _check_dtypes(arrays: dict[str, np.ndarray], name: str) -> None:
    if arrays["time_s"].dtype != np.float64:
        raise TrajectoryFormatError(f"{name}: time_s must be float64, got {arrays['time_s'].dtype}")
    if arrays["starts"].dtype.kind not in "iu":
        raise TrajectoryFormatError(f"{name}: starts must be integer offsets, got {arrays['starts'].dtype}")
    for f in ("pos_m", "quat_wxyz", "gripper_width_m"):
        if arrays[f].dtype.kind != "f":
            raise TrajectoryFormatError(f"{name}: {f} must be floating point, got {arrays[f].dtype}")


def _validate_meta(meta: dict[str, Any], name: str) -> None:
    missing = [k for k in REQUIRED_META if k not in meta]
    if missing:
        raise TrajectoryFormatError(f"{name}: meta_json lacks {', '.join(missing)}")
    if meta["format"] != FORMAT_NAME:
        raise TrajectoryFormatError(f"{name}: meta format is {meta['format']!r}, not {FORMAT_NAME!r}")
    version = meta["version"]
    if not isinstance(version, int) or isinstance(version, bool) or version != FORMAT_VERSION:
        hint = "update umi_traj" if isinstance(version, int) and version > FORMAT_VERSION else "regenerate the file"
        raise TrajectoryFormatError(
            f"{name}: unknown format version {version!r} (this reader knows version {FORMAT_VERSION}; {hint})"
        )
    rate = meta["sample_rate_hz"]
    if not isinstance(rate, int | float) or isinstance(rate, bool) or not math.isfinite(rate) or rate <= 0:
        raise TrajectoryFormatError(f"{name}: sample_rate_hz must be a positive number, got {rate!r}")
