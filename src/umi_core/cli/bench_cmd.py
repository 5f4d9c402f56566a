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
from umi_core.cli.common import JsonOpt, console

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
