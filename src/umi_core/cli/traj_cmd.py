"""``umi traj ...``: end-effector trajectory sets for WBC training: generate, import, show, stats."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.progress import Progress
from rich.table import Table

from umi_core.cli import app
from umi_core.cli.common import JsonOpt, console, err_console, fail

traj_app = typer.Typer(
    help="End-effector trajectory sets (docs/trajectories.md): generate, import, show, stats.", no_args_is_help=True
)
app.add_typer(traj_app, name="traj")

KINDS_HELP = "toss, pick, push, reorient or random (the official ablation)"
OutOpt = Annotated[Path, typer.Option("--out", "-o", help="trajectory set to write (.npz)")]


def _load(file: Path):
    from umi_traj.trajset import TrajectoryFormatError, TrajectorySet

    try:
        return TrajectorySet.load(file)
    except TrajectoryFormatError as exc:
        fail(str(exc))


def _save(ts, out: Path) -> None:
    from umi_traj.trajset import TrajectoryFormatError

    try:
        ts.save(out)
    except (TrajectoryFormatError, OSError) as exc:
        fail(f"cannot write {out}: {exc}")
    durations = ts.durations_s
    console.print(
        f"wrote {len(ts)} {ts.kind} trajectories ({durations.min():.2f}-{durations.max():.2f} s at "
        f"{ts.sample_rate_hz:g} Hz, {out.stat().st_size / 1e6:.2f} MB) to {out}"
    )


@traj_app.command()
def generate(
    kind: Annotated[str, typer.Option("--kind", help=KINDS_HELP)],
    out: OutOpt,
    count: Annotated[int | None, typer.Option("--count", "-n", help="trajectories (default 100; random 400)")] = None,
    seed: Annotated[int, typer.Option(help="seed: trajectory k is the same for any --count")] = 0,
    duration_s: Annotated[
        float | None,
        typer.Option("--duration-s", help="random: walk length (default 15); others: hold the last pose to / cut at"),
    ] = None,
    rate_hz: Annotated[float, typer.Option("--rate-hz", help="sample rate (the physics rate)")] = 200.0,
    version: Annotated[int | None, typer.Option(
        "--generator-version", help="an earlier generator version's trajectories (default: the current one)")] = None,
) -> None:
    """Human-like manipulation trajectories from minimum-jerk moves, or the official random ablation."""
    from umi_traj.generators import DEFAULT_COUNT, GENERATOR_VERSION, KINDS
    from umi_traj.generators import generate as run_generate

    if kind not in KINDS:
        fail(f"unknown trajectory kind {kind!r}: use {KINDS_HELP}")
    if rate_hz <= 0:
        fail(f"--rate-hz must be positive, got {rate_hz:g}")
    n = DEFAULT_COUNT[kind] if count is None else count
    with Progress(console=console, transient=True) as bar:
        task = bar.add_task(f"{kind} trajectories", total=n)
        try:
            ts = run_generate(kind, n, seed, rate_hz, duration_s,
                              progress=lambda done, total: bar.update(task, completed=done),
                              version=GENERATOR_VERSION if version is None else version)
        except ValueError as exc:
            fail(str(exc))
    _save(ts, out)


@traj_app.command("import")
def import_(
    file: Annotated[Path, typer.Argument(help="official UMI-on-Legs .pkl, or UMI dataset.zarr.zip")],
    out: OutOpt,
    fmt: Annotated[str, typer.Option("--format", help="auto, umi-on-legs (pickle) or umi-zarr")] = "auto",
    kind: Annotated[str | None, typer.Option("--kind", help="label stored as the set's kind (e.g. toss)")] = None,
    gripper: Annotated[int, typer.Option(help="umi-zarr: which gripper (robot{i}_*) to import")] = 0,
    fps: Annotated[float | None, typer.Option(help="umi-zarr: frame rate of the dataset (default 59.94)")] = None,
    rate_hz: Annotated[float, typer.Option("--rate-hz", help="umi-zarr: resample to this rate")] = 200.0,
) -> None:
    """Convert real trajectories into a trajectory set (UMI: -90 deg about z, 200 Hz, start xy at 0)."""
    from umi_traj.importers import UMI_FPS, TrajectoryImportError, detect_format, import_file

    try:
        resolved = detect_format(file) if fmt == "auto" and file.exists() else fmt
    except TrajectoryImportError as exc:
        fail(str(exc))
    options = {}
    if resolved == "umi-on-legs":
        err_console.print(
            f"[yellow]warning:[/] {file} is a pickle: unpickling can execute code from the file. It is loaded with an "
            "unpickler that allows only numpy arrays, but import only files you trust.", highlight=False
        )
    elif resolved == "umi-zarr":
        options = {"gripper": gripper, "fps": fps or UMI_FPS, "rate_hz": rate_hz}
    try:
        with console.status(f"importing {file}"):
            ts = import_file(file, resolved, kind=kind, **options)
    except TrajectoryImportError as exc:
        fail(str(exc))
    _save(ts, out)


@traj_app.command()
def show(
    file: Annotated[Path, typer.Argument(help="trajectory set (.npz)")],
    index: Annotated[int, typer.Option("--index", "-k", help="trajectory to plot")] = 0,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="PNG to write (default: FILE.kINDEX.png)")] = None,
) -> None:
    """Plot one trajectory (position, speed, angular speed, gripper; xy and xz paths) and summarise the set."""
    from umi_traj.analysis import plot_trajectory, set_stats, trajectory_summary

    ts = _load(file)
    if not 0 <= index < len(ts):
        fail(f"{file} has {len(ts)} trajectories: -k must be in 0..{len(ts) - 1}, got {index}")
    stats = set_stats(ts, str(file))
    table = Table("kind", "count", "duration s", "peak speed m/s", "mean speed m/s", "peak ang. speed rad/s",
                  title=f"{file}: {len(ts)} trajectories at {ts.sample_rate_hz:g} Hz ({ts.meta.get('source', '')})")

    def span(r: dict[str, float], fmt: str = ".2f") -> str:
        return f"{r['min']:{fmt}} / {r['mean']:{fmt}} / {r['max']:{fmt}}"

    for kind, s in stats["kinds"].items():
        table.add_row(kind, str(s["count"]), span(s["duration_s"]), span(s["peak_speed_mps"]),
                      span(s["mean_speed_mps"]), span(s["peak_angular_speed_radps"]))
    one = trajectory_summary(ts[index])
    table.add_row(f"#{index}", "1", f"{one['duration_s']:.2f}", f"{one['peak_speed_mps']:.2f} at "
                  f"{one['peak_speed_at_s']:.2f} s", f"{one['mean_speed_mps']:.2f}",
                  f"{one['peak_angular_speed_radps']:.2f}")
    table.caption = "min / mean / max over trajectories; last row: the plotted trajectory"
    console.print(table)
    png = out or file.with_name(f"{file.name}.k{index}.png")
    try:
        plot_trajectory(ts, index, png)
    except ImportError as exc:
        fail(f"plotting needs matplotlib ({exc}): pip install -e '.[train]'")
    console.print(f"plot: {png}")


@traj_app.command()
def stats(
    file: Annotated[Path, typer.Argument(help="trajectory set (.npz)")],
    as_json: JsonOpt = False,
) -> None:
    """Per-kind numbers: duration, peak/mean TCP and angular speed, workspace, toss release and push speeds."""
    from umi_traj.analysis import set_stats

    result = set_stats(_load(file), str(file))
    if as_json:
        print(json.dumps(result))
        return
    table = Table("kind", "measure", "min", "mean", "max",
                  title=f"umi traj stats {file} ({result['count']} trajectories)")
    for kind, s in result["kinds"].items():
        for key, value in s.items():
            if isinstance(value, dict):
                table.add_row(kind, key, f"{value['min']:.3f}", f"{value['mean']:.3f}", f"{value['max']:.3f}")
            elif isinstance(value, list):
                table.add_row(kind, key, ", ".join(f"{x:.3f}" for x in value), "", "")
            else:
                table.add_row(kind, key, f"{value:g}" if isinstance(value, float) else str(value), "", "")
    console.print(table)
