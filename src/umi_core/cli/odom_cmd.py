"""``umi bench odom``: odometry latency compensation, with and without, on a simulated robot (umi_odom.bench)."""

from __future__ import annotations

import importlib.util
import json
from dataclasses import asdict
from typing import Annotated

import typer
from rich.progress import Progress
from rich.table import Table

from umi_core.cli.bench_cmd import bench_app
from umi_core.cli.common import JsonOpt, console, fail


@bench_app.command("odom")
def odom(
    latency_ms: Annotated[float, typer.Option("--latency-ms", help="pose latency to compensate (paper: 140)")] = 140.0,
    seconds: Annotated[float, typer.Option("--seconds", help="simulated seconds per scenario")] = 30.0,
    rate_hz: Annotated[float, typer.Option("--rate-hz", help="pose measurement rate (ARKit: 60)")] = 60.0,
    seed: Annotated[int, typer.Option(help="seed of pushes and sensor noise")] = 0,
    as_json: JsonOpt = False,
) -> None:
    """Position and yaw error of a delayed pose against the current truth, uncompensated vs forward-integrated."""
    # Imported here: the CLI must work on machines without MuJoCo (the robot's Jetson).
    if importlib.util.find_spec("mujoco") is None:
        fail("umi bench odom needs MuJoCo, which is not installed here: pip install -e '.[sim]'")
    from umi_odom.bench import run_odom_bench

    try:
        if as_json:
            result = run_odom_bench(seconds=seconds, latency_ms=latency_ms, measurement_rate_hz=rate_hz, seed=seed)
            print(json.dumps(asdict(result)))
            return
        with Progress(console=console, transient=True) as bar:
            tasks: dict[str, int] = {}

            def progress(scenario: str, fraction: float) -> None:
                if scenario not in tasks:
                    tasks[scenario] = bar.add_task(f"scenario {scenario}", total=1.0)
                bar.update(tasks[scenario], completed=fraction)

            result = run_odom_bench(seconds=seconds, latency_ms=latency_ms, measurement_rate_hz=rate_hz, seed=seed,
                                    progress=progress)
    except ValueError as exc:
        fail(str(exc))
    table = Table("case", "n", "pos mean mm", "pos p95 mm", "yaw mean deg", "yaw p95 deg",
                  title=f"odom, {result.latency_ms:g} ms latency, {result.measurement_rate_hz:g} Hz poses, "
                        f"{result.seconds_per_scenario:g} s per scenario, {result.machine}")
    for s in result.scenarios:
        u, c = s.uncompensated, s.compensated
        table.add_row(
            f"{s.scenario}, {s.sensors}", str(s.samples),
            f"{u.position_mean_m * 1e3:.2f} -> {c.position_mean_m * 1e3:.2f} ({s.ratio_position_mean:.3f})",
            f"{u.position_p95_m * 1e3:.2f} -> {c.position_p95_m * 1e3:.2f} ({s.ratio_position_p95:.3f})",
            f"{u.yaw_mean_deg:.3f} -> {c.yaw_mean_deg:.3f} ({s.ratio_yaw_mean:.3f})",
            f"{u.yaw_p95_deg:.3f} -> {c.yaw_p95_deg:.3f} ({s.ratio_yaw_p95:.3f})",
        )
    console.print(table)
    console.print("each cell: uncompensated -> compensated (ratio; < 1: compensation helps)")
