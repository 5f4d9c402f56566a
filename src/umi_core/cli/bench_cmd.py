"""``umi bench ...``: benchmarks that print ratios measured side by side in one run."""

from __future__ import annotations

import json
import platform
from dataclasses import asdict
from pathlib import Path
from typing import Annotated

import typer
from rich.progress import Progress
from rich.table import Table

from umi_core.cli import app
from umi_core.cli.common import JsonOpt, console, fail
from umi_core.compose import SIM_COMPOSE, SIM_COMPOSE_SHOWN

bench_app = typer.Typer(help="Benchmarks (ratios measured side by side in one run).", no_args_is_help=True)
app.add_typer(bench_app, name="bench")


@bench_app.command()
def bus(
    rounds: Annotated[int, typer.Option(min=1, help="round trips per path")] = 2000,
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
    table.add_row("raw zenoh + protobuf + schema and finiteness checks", f"{result.checked_p50_us:.1f}",
                  f"{result.checked_p99_us:.1f}")
    table.add_row("raw zenoh + protobuf codec", f"{result.protobuf_p50_us:.1f}", f"{result.protobuf_p99_us:.1f}")
    table.add_row("raw zenoh-python", f"{result.raw_p50_us:.1f}", f"{result.raw_p99_us:.1f}")
    table.add_row("ratio typed/raw", f"{result.ratio_p50:.3f}", f"{result.ratio_p99:.3f}")
    table.add_row("ratio typed/protobuf", f"{result.ratio_p50_vs_protobuf:.3f}", "")
    table.add_row("ratio checked/raw", f"{result.ratio_p50_checked:.3f}", "")
    console.print(table)


@bench_app.command()
def sim(
    seconds: Annotated[float, typer.Option(min=0.1, help="simulated seconds per real-time-factor run")] = 5.0,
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
    try:
        worlds = [int(w) for w in warp_worlds.split(",") if w.strip()]
    except ValueError:
        fail(f"--warp-worlds {warp_worlds!r}: give world counts separated by commas, e.g. 1,64")
    if any(w < 1 for w in worlds):
        fail(f"--warp-worlds {warp_worlds!r}: each world count must be at least 1")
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


StackSecondsOpt = Annotated[float, typer.Option(min=0.0, help="seconds of toss per stack run (0: compute only)")]


@bench_app.command()
def wbc(
    steps: Annotated[int, typer.Option(min=1, help="control steps timed for the compute part")] = 3000,
    core: Annotated[int, typer.Option(help="CPU core to pin the compute part to (-1: no pinning)")] = 0,
    stack_seconds: StackSecondsOpt = 10.0,
    compose: Annotated[Path, typer.Option(help="the sim stack", show_default=SIM_COMPOSE_SHOWN)] = SIM_COMPOSE,
    as_json: JsonOpt = False,
) -> None:
    """WBC compute per step on one core (p50/p99, both backends side by side); in the whole sim stack
    (compose/sim.yaml) tracking a toss, time-sharing and then at real-time priority: the control path (joint
    state sent -> its command received) and the 50 Hz period jitter."""
    try:
        from umi_wbc.bench import run_wbc_compute_bench, run_wbc_stack_bench
    except ImportError as exc:
        fail(f"the WBC runtime is not installed ({exc}): pip install -e '.[sim,robot,train]'")
    with console.status("timing the control step"):
        result = run_wbc_compute_bench(steps, None if core < 0 else core)
    if stack_seconds > 0:
        with console.status(f"running {compose} twice, {stack_seconds:g} s of toss each"):
            try:
                result["stack"] = run_wbc_stack_bench(stack_seconds, compose)
            except RuntimeError as exc:
                fail(f"the stack part failed: {exc}")
        for key in ("control_path_p99_ms", "jitter_p99_ms"):
            result[key] = result["stack"][key]
    result["machine"] = platform.node()
    if as_json:
        print(json.dumps(result))
        return
    table = Table("measure", "p50", "p99", title=f"umi bench wbc ({result['controller']})")
    for part in [k for k in result if k.startswith("step_") and k != "step_us"] + ["eager_obs_us", "eager_forward_us"]:
        table.add_row(f"{part.removesuffix('_us')} (us)", f"{result[part]['p50']:.1f}", f"{result[part]['p99']:.1f}")
    if "stack" in result:
        for name in ("timesharing", "realtime"):
            st = result["stack"][name]
            table.add_row(f"control path, {name} (ms)", f"{st['control_path_p50_ms']:.2f}",
                          f"{st['control_path_p99_ms']:.2f}")
            table.add_row(f"period jitter, {name} (ms)", "", f"{st['jitter_p99_ms']:.2f}")
    console.print(table)


@bench_app.command()
def policy(
    encoder: Annotated[str, typer.Option(help="timm encoder, or 'none' for a low-dim-only policy (a CPU check)")]
    = "vit_base_patch16_clip_224.openai",
    horizon: Annotated[int, typer.Option(min=1, help="action steps output (the toss task: 64)")] = 64,
    down_dims: Annotated[str, typer.Option(help="the U-Net's channels per level (UMI: 256,512,1024)")]
    = "256,512,1024",
    device: Annotated[str | None, typer.Option(help="cuda:0 or cpu (default: a GPU if present)")] = None,
    runs: Annotated[int, typer.Option(min=1, help="timed inferences per variant")] = 50,
    e2e_seconds: Annotated[float, typer.Option(min=0.0, help="seconds of the end-to-end part (0: skip)")] = 10.0,
    out: Annotated[Path | None, typer.Option(help="also write the JSON here (docs/results/policy/bench.json)")]
    = None,
    as_json: JsonOpt = False,
) -> None:
    """Diffusion-policy inference p50/p99, eager vs CUDA graph (fp32, bf16), side by side; and the end-to-end
    observation -> trajectory latency through Zenoh with the policy server in its own process."""
    try:
        from umi_policy.bench import bench_policy, e2e_bench, inference_bench
        from umi_policy.diffusion import PolicyConfigError
    except ImportError as exc:
        fail(f"the policy stack is not installed ({exc}): pip install -e '.[desktop]'")
    try:
        dims = tuple(int(d) for d in down_dims.split(","))
    except ValueError:
        fail(f"--down-dims {down_dims!r}: give integers separated by commas, e.g. 256,512,1024")
    try:
        model = bench_policy(encoder, horizon, dims, device=device)
    except PolicyConfigError as exc:
        fail(str(exc))
    with console.status(f"timing {runs} inferences per variant on {next(model.parameters()).device}"):
        result = inference_bench(model, runs=runs)
    if e2e_seconds > 0:
        with console.status(f"the policy server in its own process, {e2e_seconds:g} s"):
            try:
                result["e2e"] = e2e_bench(model, e2e_seconds)
            except RuntimeError as exc:
                fail(f"the end-to-end part failed: {exc}")
    result["machine"] = platform.node()
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=1))
    if as_json:
        print(json.dumps(result))
        return
    table = Table("variant", "p50 ms", "p99 ms", "speed-up (p50)",
                  title=f"umi bench policy ({result['encoder'] or 'low-dim only'}, {result['frames']} frames, "
                        f"{result['ddim_steps']} DDIM steps, {result['horizon']} steps, {result['device']})")
    for name in ("eager_fp32", "eager_bf16", "graph_fp32", "graph_bf16"):
        if name in result:
            r = result[name]
            table.add_row(name, f"{r['p50_ms']:.1f}", f"{r['p99_ms']:.1f}", f"{r['speedup_p50_vs_eager_fp32']:.2f}")
    if "e2e" in result:
        e = result["e2e"]
        table.add_row("end to end (obs -> trajectory)", f"{e['e2e_p50_ms']:.1f}", f"{e['e2e_p99_ms']:.1f}", "")
    console.print(table)
