"""Training curves from runs' metrics.jsonl (written every PPO iteration by train.py): one PNG, a run per line."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

PANELS = (  # (metrics key, axis label, scale)
    ("mean_reward", "mean episode return", 1.0),
    ("pos_err_m", "position error EMA (cm)", 100.0),
    ("orn_err_rad", "orientation error EMA (deg)", 57.29577951308232),
    ("mean_episode_s", "mean episode length (s)", 1.0),
)


def read_metrics(run_dir: str | Path) -> list[dict]:
    """A run's rows: its metrics.jsonl, or metrics.jsonl.gz (the committed results keep them gzipped: a 2000-
    iteration run's rows are 600 kB as text, a fifth of that compressed)."""
    path = Path(run_dir) / "metrics.jsonl"
    if path.exists():
        text = path.read_text()
    elif path.with_suffix(".jsonl.gz").exists():
        text = gzip.decompress(path.with_suffix(".jsonl.gz").read_bytes()).decode()
    else:
        raise FileNotFoundError(f"{path} not found: give a run directory made by `umi wbc train`")
    rows = [json.loads(line) for line in text.splitlines() if line.strip()]
    # A chunk killed after its last checkpoint leaves rows of iterations that the chunk resumed from that
    # checkpoint writes again: the later row of an iteration is the one the run went on from.
    by_it = {r["it"]: r for r in rows}
    return [by_it[it] for it in sorted(by_it)]


def run_wall_s(rows: list[dict]) -> list[float]:
    """Each row's training time since the run's start (read_metrics' rows, in order). Each process's rows count
    their time from its own start (a resumed chunk's clock starts again), so a row's time is its own plus each
    earlier process's last. A row names its process (``process_start_unix_s``); in files from before that, a
    clock that goes back marks a new process (which misses a short chunk that took longer than the one before
    it)."""
    out, total, run_s, prev_s, prev_process = [], 0.0, 0.0, -1.0, None
    for row in rows:
        process = row.get("process_start_unix_s")
        new_process = (process != prev_process) if process is not None else (row["wall_s"] < prev_s)
        if new_process:
            total, run_s = total + run_s, 0.0
        prev_s = run_s = row["wall_s"]
        prev_process = process
        out.append(total + run_s)
    return out


def plot_curves(runs: dict[str, str | Path], out_png: str | Path, x: str = "it") -> Path:
    """runs: label -> run directory; x: "it" (PPO iterations) or "wall_s" (the run's training time, summed over
    its chunks)."""
    import matplotlib

    matplotlib.use("Agg")  # files only: no display on the GPU box or CI
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(PANELS), figsize=(4.2 * len(PANELS), 3.4))
    for label, run in runs.items():
        rows = read_metrics(run)
        xs = run_wall_s(rows) if x == "wall_s" else [r[x] for r in rows]
        for ax, (key, ylabel, scale) in zip(axes, PANELS, strict=True):
            pts = [(at, r[key] * scale) for at, r in zip(xs, rows, strict=True) if r.get(key) is not None]
            if pts:
                ax.plot(*zip(*pts, strict=True), label=label, linewidth=1.2)
            ax.set_ylabel(ylabel)
            ax.set_xlabel("PPO iteration" if x == "it" else "wall clock (s)")
            ax.grid(alpha=0.3)
    for ax in axes[1:3]:
        ax.set_yscale("log")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png
