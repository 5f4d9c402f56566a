"""``umi bench ...``: benchmarks that print ratios measured side by side in one run."""

from __future__ import annotations

import json
import platform
from dataclasses import asdict
from typing import Annotated

import typer
from rich.progress import Progress
from rich.table import Table

from umi_core.cli import app
from umi_core.cli.common import JsonOpt, console, fail

bench_app = typer.Typer(help="Benchmarks (ratios measured side by side in one run).", no_args_is_help=True)
app.add_typer(bench_app, name="bench")


@bench_app.command()
def bus(
    rounds: Annotated[int, typer.Option(help="round trips per path")] = 2000,
    as_json: JsonOpt = False,
) -> None:
    """Round trip of a JointState-size message: typed layer vs raw zenoh-python, same session config."""
    from umi_core.bench import run_bus_bench

    if as_json:
        result = run_bus_bench(rounds=rounds)
        print(json.dumps(asdict(result)))
        return
    with Progress(console=console, transient=True) as bar:
        task = bar.add_task("round trips", total=rounds)
        result = run_bus_bench(rounds=rounds, progress=lambda done, total: bar.update(task, completed=done))
    table = Table("path", "p50 us", "p99 us", title=f"bus round trip, {result.message_bytes} B JointState, "
                  f"{result.rounds_each} rounds each, {platform.node()}")
    table.add_row("typed (umi_core.bus)", f"{result.typed_p50_us:.1f}", f"{result.typed_p99_us:.1f}")
    table.add_row("raw zenoh + protobuf codec", f"{result.protobuf_p50_us:.1f}", f"{result.protobuf_p99_us:.1f}")
    table.add_row("raw zenoh-python", f"{result.raw_p50_us:.1f}", f"{result.raw_p99_us:.1f}")
    table.add_row("ratio typed/raw", f"{result.ratio_p50:.3f}", f"{result.ratio_p99:.3f}")
    table.add_row("ratio typed/protobuf", f"{result.ratio_p50_vs_protobuf:.3f}", "")
    console.print(table)


@bench_app.command()
def sim(
    seconds: Annotated[float, typer.Option(help="simulated seconds per real-time-factor run")] = 5.0,
    warp_worlds: Annotated[str, typer.Option(help="MuJoCo Warp world counts, comma-separated ('' = none)")] = "1,64",
    device: Annotated[str | None, typer.Option(help="warp device: cuda:0, cpu (default: a GPU if present)")] = None,
    cpu_rtf: Annotated[bool, typer.Option("--cpu-rtf/--no-cpu-rtf", help="measure the CPU service")] = True,
    as_json: JsonOpt = False,
) -> None:
    """Simulator speed: CPU real-time factor (camera off/on) and MuJoCo Warp steps/s per world count."""
    try:
        from umi_sim.bench import run_sim_bench
    except ImportError as exc:
        fail(f"the simulator is not installed ({exc}): pip install -e '.[sim]'")
    worlds = [int(w) for w in warp_worlds.split(",") if w.strip()]
    with console.status("measuring the simulator"):
        result = run_sim_bench(seconds, worlds, device=device, cpu_rtf=cpu_rtf)
    result["machine"] = platform.node()
    if as_json:
        print(json.dumps(result))
        return
    table = Table("measure", "value", title="umi bench sim")
    for k, v in result.items():
        table.add_row(k, f"{v:.3f}" if isinstance(v, float) else str(v))
    console.print(table)


@bench_app.command()
def wbc(
    steps: Annotated[int, typer.Option(help="control steps timed")] = 3000,
    core: Annotated[int, typer.Option(help="CPU core to pin to (-1: no pinning)")] = 0,
    as_json: JsonOpt = False,
) -> None:
    """WBC compute per control step on one core: shared observation + forward pass (p50/p99)."""
    try:
        from umi_wbc.bench import run_wbc_compute_bench
    except ImportError as exc:
        fail(f"the WBC runtime is not installed ({exc}): pip install -e '.[sim,train]'")
    result = run_wbc_compute_bench(steps, None if core < 0 else core)
    result["machine"] = platform.node()
    if as_json:
        print(json.dumps(result))
        return
    table = Table("part", "p50 us", "p99 us", title=f"umi bench wbc ({result['controller']})")
    for part in ("step_us", "eager_obs_us", "eager_forward_us"):
        table.add_row(part.removesuffix("_us"), f"{result[part]['p50']:.1f}", f"{result[part]['p99']:.1f}")
    console.print(table)
