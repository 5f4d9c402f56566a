"""Numbers and plots of a trajectory set: what a reviewer checks (do tosses reach 2-3 m/s? do pushes stay slow?).

Speeds are central finite differences of the stored samples (5 ms at 200 Hz), not the generators' analytic ones.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from umi_traj.rotations import angular_speed_radps, linear_speed_mps
from umi_traj.trajset import Trajectory, TrajectorySet


def trajectory_summary(tr: Trajectory) -> dict[str, Any]:
    v = linear_speed_mps(tr.pos_m, tr.time_s)
    w = angular_speed_radps(tr.quat_wxyz, tr.time_s)
    out: dict[str, Any] = {
        "index": tr.index,
        "kind": tr.info.get("kind", "unknown"),
        "duration_s": tr.duration_s,
        "samples": len(tr),
        "peak_speed_mps": float(v.max()),
        "mean_speed_mps": float(v.mean()),
        "peak_angular_speed_radps": float(w.max()),
        "mean_angular_speed_radps": float(w.mean()),
        "peak_speed_at_s": float(tr.time_s[int(np.argmax(v))]),
        "pos_min_m": tr.pos_m.min(axis=0).astype(float).tolist(),
        "pos_max_m": tr.pos_m.max(axis=0).astype(float).tolist(),
        "max_horizontal_radius_m": float(np.linalg.norm(tr.pos_m[:, :2], axis=1).max()),
        "gripper_min_m": float(tr.gripper_width_m.min()),
        "gripper_max_m": float(tr.gripper_width_m.max()),
    }
    events = tr.info.get("events_s", {})
    if "release_s" in events and out["kind"] == "toss":
        out["release_speed_mps"] = float(v[_index(tr, events["release_s"])])
    if "push_start_s" in events and "push_end_s" in events:
        seg = v[_index(tr, events["push_start_s"]):_index(tr, events["push_end_s"]) + 1]
        out["push_peak_speed_mps"] = float(seg.max())
    if "cruise_start_s" in events and "cruise_end_s" in events:
        lo, hi = _index(tr, events["cruise_start_s"]), _index(tr, events["cruise_end_s"])
        if hi > lo:
            out["push_cruise_speed_mps"] = float(np.median(v[lo:hi + 1]))
    return out


def _index(tr: Trajectory, t_s: float) -> int:
    return int(np.clip(np.searchsorted(tr.time_s, t_s - 1e-9), 0, len(tr) - 1))


def _range(values: list[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=np.float64)
    return {"min": float(a.min()), "mean": float(a.mean()), "max": float(a.max())}


def set_stats(ts: TrajectorySet, source: str = "") -> dict[str, Any]:
    """Per-kind summary: count; ranges (min/mean/max over trajectories) of duration, peak and mean TCP speed,
    peak angular speed; the workspace; kind-specific checks (toss release speed, push speeds)."""
    per = [trajectory_summary(tr) for tr in ts]
    kinds: dict[str, Any] = {}
    for kind in sorted({p["kind"] for p in per}):
        rows = [p for p in per if p["kind"] == kind]
        entry: dict[str, Any] = {
            "count": len(rows),
            "duration_s": _range([r["duration_s"] for r in rows]),
            "peak_speed_mps": _range([r["peak_speed_mps"] for r in rows]),
            "mean_speed_mps": _range([r["mean_speed_mps"] for r in rows]),
            "peak_angular_speed_radps": _range([r["peak_angular_speed_radps"] for r in rows]),
            "mean_angular_speed_radps": _range([r["mean_angular_speed_radps"] for r in rows]),
            "pos_min_m": np.min([r["pos_min_m"] for r in rows], axis=0).tolist(),
            "pos_max_m": np.max([r["pos_max_m"] for r in rows], axis=0).tolist(),
            "max_horizontal_radius_m": max(r["max_horizontal_radius_m"] for r in rows),
        }
        for key in ("release_speed_mps", "push_peak_speed_mps", "push_cruise_speed_mps"):
            vals = [r[key] for r in rows if key in r]
            if vals:
                entry[key] = _range(vals)
        kinds[kind] = entry
    return {
        "file": source,
        "count": len(ts),
        "samples": int(len(ts.time_s)),
        "sample_rate_hz": ts.sample_rate_hz,
        "source": ts.meta.get("source", ""),
        "seed": ts.meta.get("seed"),
        "kinds": kinds,
    }


def plot_trajectory(ts: TrajectorySet, k: int, out_path: str | Path) -> Path:
    """PNG of trajectory k: position components, speed, angular speed and gripper width against time (events
    marked), beside its xy (top) and xz (side) paths."""
    import matplotlib

    matplotlib.use("Agg")  # files only: no display on robots, CI or the GPU box
    import matplotlib.pyplot as plt

    tr = ts[k]
    t = tr.time_s
    v = linear_speed_mps(tr.pos_m, t)
    w = angular_speed_radps(tr.quat_wxyz, t)
    events = tr.info.get("events_s", {})
    fig = plt.figure(figsize=(13, 9), layout="constrained")
    grid = fig.add_gridspec(4, 2, width_ratios=(1.6, 1.0))
    axes = [fig.add_subplot(grid[i, 0]) for i in range(4)]
    for ax in axes[1:]:
        ax.sharex(axes[0])
    for i, name in enumerate("xyz"):
        axes[0].plot(t, tr.pos_m[:, i], label=name)
    axes[0].set_ylabel("position m")
    axes[0].legend(loc="lower left", ncols=3, fontsize=8)
    axes[1].plot(t, v, color="C3")
    axes[1].set_ylabel("speed m/s")
    axes[2].plot(t, w, color="C4")
    axes[2].set_ylabel("angular speed rad/s")
    axes[3].plot(t, tr.gripper_width_m * 1000.0, color="C2")
    axes[3].set_ylabel("gripper mm")
    axes[3].set_xlabel("time s")
    for ax in axes:
        ax.grid(alpha=0.3)
        for name, te in events.items():
            ax.axvline(te, color="0.5", lw=0.7, ls=":")
            if ax is axes[0]:
                ax.annotate(name.removesuffix("_s"), (te, 1.0), xycoords=("data", "axes fraction"), rotation=90,
                            fontsize=7, va="top", ha="right", color="0.35")
    top = fig.add_subplot(grid[0:2, 1])
    side = fig.add_subplot(grid[2:4, 1])
    sc = top.scatter(tr.pos_m[:, 0], tr.pos_m[:, 1], c=v, s=2, cmap="viridis")
    top.plot(0.0, 0.0, "k+", ms=10)
    top.set_xlabel("x m (forward)")
    top.set_ylabel("y m (left)")
    top.set_title("top view (xy), colour = speed")
    top.set_aspect("equal", adjustable="datalim")
    side.scatter(tr.pos_m[:, 0], tr.pos_m[:, 2], c=v, s=2, cmap="viridis")
    side.set_xlabel("x m (forward)")
    side.set_ylabel("z m (height)")
    side.set_title("side view (xz)")
    side.set_aspect("equal", adjustable="datalim")
    fig.colorbar(sc, ax=[top, side], label="speed m/s", shrink=0.6)
    for ax in (top, side):
        ax.grid(alpha=0.3)
    fig.suptitle(f"trajectory {k} of {len(ts)} ({tr.info.get('kind', ts.kind)}): {tr.duration_s:.2f} s, "
                 f"peak {v.max():.2f} m/s, {w.max():.2f} rad/s")
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
