"""``umi up | down | status | demo``: start, stop and watch compositions (see umi_core.launcher)."""

from __future__ import annotations

import glob
import json
import os
import re
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Annotated, Any

import typer
from rich import box
from rich.console import Console
from rich.table import Table

from umi_core import launcher
from umi_core.cli import app
from umi_core.cli.common import (
    ComposeOpt,
    ConnectOpt,
    JsonOpt,
    NetemOpt,
    console,
    err_console,
    fail,
    open_bus,
)
from umi_core.compose import SIM_COMPOSE, SIM_COMPOSE_SHOWN, Compose, ComposeError, load
from umi_core.record import read_messages
from umi_core.streams import STREAMS

ComposeArg = Annotated[Path, typer.Argument(help="compose file, e.g. compose/sim.yaml")]
SetOpt = Annotated[
    list[str] | None,
    typer.Option("--set", help="override a service parameter: SERVICE.PARAM=VALUE (repeatable)"),
]

# `umi demo`: how long the composition may take until every service is live.
DEMO_START_TIMEOUT_S = 60.0  # the simulator loads its model and opens a GL context first


def _print_streams(report: dict[str, Any]) -> None:
    table = Table("stream", "Hz", "nominal Hz", title="streams (over the last 2 s)", box=box.SIMPLE)
    for name, rate in sorted(report.get("stream_rates_hz", {}).items()):
        nominal = STREAMS[name].rate_hz
        table.add_row(name, f"{rate:.1f}", f"{nominal:g}" if nominal else "-")
    console.print(table)
    robot = report.get("robot")
    if robot:
        contacts = ", ".join(robot["non_foot_contacts"]) or "feet only"
        console.print(f"robot: trunk at {robot['trunk_height_m']:.3f} m after {robot['sim_time_s']:g} s simulated, "
                      f"touching the ground with: {contacts}", highlight=False)


@app.command()
def up(
    compose: ComposeArg,
    host: Annotated[
        str | None,
        typer.Option(
            "--host", help="host of the compose file to start (default: every host, all on this machine)"
        ),
    ] = None,
    detach: Annotated[
        bool, typer.Option("--detach", "-d", help="run in the background; stop with `umi down`")
    ] = False,
    overrides: SetOpt = None,
    netem: NetemOpt = None,
) -> None:
    """Start the router and the services of a compose file and supervise them (Ctrl-C stops everything)."""
    try:
        code = launcher.up(compose, host, overrides or [], netem or [], detach=detach)
    except launcher.LaunchError as exc:
        fail(str(exc), exc.exit_code)
    raise typer.Exit(code)


@app.command()
def down(
    target: Annotated[
        str | None,
        typer.Argument(help="composition name or compose file (default: every running composition)"),
    ] = None,
    all_: Annotated[
        bool, typer.Option("--all", help="stop every running composition of this state dir")
    ] = False,
) -> None:
    """Stop a composition started with `umi up` (its supervisor, router and services)."""
    try:
        results = launcher.down(target, all=all_)
    except launcher.LaunchError as exc:
        fail(str(exc), exc.exit_code)
    if not results:
        console.print(f"nothing is running (state dir {launcher.state_dir()})", highlight=False)
    for r in results:
        console.print(_down_line(r), highlight=False, soft_wrap=True)


def _down_line(result: dict[str, Any]) -> str:
    stopped = ", ".join(f"{c['name']} (pid {c['pid']})" for c in result["stopped"]) or "no child was running"
    if result["supervisor_was_running"]:
        return f"stopped {result['name']}: supervisor pid {result['supervisor_pid']}; {stopped}"
    return f"{result['name']}: its supervisor (pid {result['supervisor_pid']}) was gone; stopped {stopped}"


def _ms(value: float) -> str:
    return f"{value:.2f}"


def print_status_table(rows: list[dict[str, Any]], title: str | None = None) -> None:
    table = Table(
        title=title,
        box=box.SIMPLE_HEAD,
        pad_edge=False,
        caption="Hz: measured/target; jitter: wake-up lateness p50/p99; ovr: missed periods; "
        "drop: inputs dropped; rej: outputs refused",
    )
    for header in (
        "service",
        "robot",
        "host",
        "pid",
        "state",
        "Hz",
        "jitter ms",
        "ovr",
        "drop",
        "rej",
        "uptime",
    ):
        numeric = header in ("pid", "ovr", "drop", "rej", "uptime")
        table.add_column(header, no_wrap=True, justify="right" if numeric else "left")
    table.add_column("last event")
    for r in rows:
        state = r["state"]
        colour = {"RUNNING": "green", "DEGRADED": "yellow", "UNKNOWN": "red"}.get(state, "white")
        looped = bool(r.get("target_rate_hz"))
        table.add_row(
            r["service"],
            r["robot"],
            r.get("host", "?"),
            str(r.get("pid", "?")),
            f"[{colour}]{state}[/]",
            f"{r['loop_rate_hz']:.0f}/{r['target_rate_hz']:g}" if looped else "-",
            f"{_ms(r['jitter_p50_ms'])}/{_ms(r['jitter_p99_ms'])}" if looped else "-",
            str(r.get("overruns", "-")),
            str(r.get("dropped", "-")),
            str(r.get("rejected", "-")),
            f"{r['uptime_s']:.0f} s" if "uptime_s" in r else "-",
            r.get("last_event", ""),
        )
    # Piped into a file or another program there is no screen width to fit: do not wrap rows.
    out = console if console.is_terminal else Console(width=200)
    out.print(table)


@app.command()
def status(
    compose: ComposeOpt = None,
    connect: ConnectOpt = None,
    as_json: JsonOpt = False,
    timeout_s: Annotated[float, typer.Option("--timeout", help="seconds to wait for answers")] = 1.0,
) -> None:
    """Services live on the bus, with their health (loop rate, jitter, drops, last event)."""
    bus = open_bus(compose, connect, source="umi-status")
    try:
        rows = launcher.status(bus, timeout_s=timeout_s)
    finally:
        bus.close()
    if as_json:
        print(json.dumps(rows))
        return
    if not rows:
        console.print("no service is live on the bus", highlight=False)
        return
    print_status_table(rows)


def _recordings(comp: Compose, rows: list[dict[str, Any]], since_s: float) -> list[str]:
    """The files of the composition's recorders: as each announced it ("recording to PATH", its last event),
    else the newest file since ``since_s`` (epoch) matching its ``output``, {...} fields as wildcards."""
    announced = {r["service"]: r.get("last_event", "") for r in rows}
    found = []
    for name, svc in comp.services.items():
        output = svc.params.get("output")
        if not svc.run.endswith(":RecorderService") or not isinstance(output, str):
            continue
        event = announced.get(name, "")
        if event.startswith("recording to "):
            found.append(os.path.abspath(event.removeprefix("recording to ")))
            continue
        pattern = re.sub(r"{[^}]*}", "*", os.path.expanduser(output))
        matches = [p for p in glob.glob(pattern) if os.path.getmtime(p) >= since_s - 1.0]
        if matches:
            found.append(os.path.abspath(max(matches, key=os.path.getmtime)))
    return found


def _crashed(comp: Compose) -> list[str]:
    """Children the supervisor saw exit (restarted or not), with how; or the supervisor itself."""
    exited = launcher.exited_children(comp.name)
    if exited is None:
        return ["supervisor"]
    return [f"{c['name']} ({c['status']}, {c['restarts']} restarts)" for c in exited]


@app.command()
def demo(
    compose: Annotated[Path, typer.Argument(help="compose file", show_default=SIM_COMPOSE_SHOWN)] = SIM_COMPOSE,
    duration_s: Annotated[float | None, typer.Option(
        "--duration", help="seconds to keep it running (5); sim-in-the-loop: the toss's length (20)")] = None,
    set_: SetOpt = None,
    out: Annotated[Path, typer.Option("--out", help="sim-in-the-loop: folder for the MCAP and the PNG")] = Path(
        ".umi/demo"),
    as_json: JsonOpt = False,
) -> None:
    """Start a composition in the background, show its status, run it a while, show it again, stop it.

    A sim-in-the-loop composition (sim, wbc, policy, recorder: compose/sim.yaml, the default) runs one episode
    instead: the policy plays its trajectory, then tracking metrics, per-link latencies, the MCAP and a PNG of
    target vs actual TCP path. Exits 0 only if every service became live and nothing crashed (sim-in-the-loop: the WBC
    tracked to the end, no fall, the recording complete)."""
    try:
        comp = load(compose, set_ or [], check_params=False)
    except ComposeError as exc:
        fail(str(exc))
    from umi_core.cli.simloop_cmd import demo_episode, is_sim_loop

    if is_sim_loop(comp):
        demo_episode(compose, out, set_ or [], duration_s, as_json)
    duration_s = 5.0 if duration_s is None else duration_s
    say = err_console.print if as_json else console.print  # with --json, stdout carries only the JSON
    since_s = time.time()
    try:
        launcher.up(compose, overrides=set_ or [], detach=True, out=sys.stderr if as_json else sys.stdout)
    except launcher.LaunchError as exc:
        fail(str(exc), exc.exit_code)
    report: dict[str, Any] = {"composition": comp.name, "services": sorted(comp.services)}
    try:
        bus = open_bus(compose, source="umi-demo")
        try:
            expected = set(comp.services)

            def ours(rows):
                return [r for r in rows if r["robot"] == comp.robot and r["service"] in expected]

            deadline = time.monotonic() + DEMO_START_TIMEOUT_S
            while True:
                rows = ours(launcher.status(bus, timeout_s=1.0))
                live = {r["service"] for r in rows if r["state"] in ("RUNNING", "DEGRADED")}
                if live >= expected or time.monotonic() > deadline or _crashed(comp) == ["supervisor"]:
                    break
                time.sleep(0.2)
            report["missing_at_start"] = sorted(expected - live)
            report["status_start"] = rows
            if not as_json:
                print_status_table(rows, title=f"{comp.name}: started")
            if report["missing_at_start"]:
                say(
                    f"not live within {DEMO_START_TIMEOUT_S:g} s: {', '.join(report['missing_at_start'])}",
                    highlight=False,
                )
            else:
                # Watch every registry stream of this robot while it runs: what `umi topic hz` would show.
                watched = {name: bus.subscriber(name, robot=comp.robot) for name in STREAMS if name != "svc/status"}
                end = time.monotonic() + duration_s
                while time.monotonic() < end and not _crashed(comp):
                    time.sleep(min(0.25, max(0.0, end - time.monotonic())))
                report["stream_rates_hz"] = {
                    name: round(sub.stats.snapshot().rate_hz, 1) for name, sub in watched.items() if sub.stats.received
                }
                truth = watched["sim/truth"].latest
                if truth is not None:
                    report["robot"] = {"trunk_height_m": round(truth.base_in_world.position_m.z, 3),
                                       "non_foot_contacts": list(truth.non_foot_contacts),
                                       "sim_time_s": round(truth.sim_time_s, 2)}
                if not as_json:
                    _print_streams(report)
            report["crashed"] = _crashed(comp)
            rows = ours(launcher.status(bus, timeout_s=1.0))
            report["status_end"] = rows
            report["missing_at_end"] = sorted(
                expected - {r["service"] for r in rows if r["state"] != "UNKNOWN"}
            )
            if not as_json:
                print_status_table(rows, title=f"{comp.name}: after {duration_s:g} s")
        finally:
            bus.close()
    finally:
        stopped = launcher.down(comp.name) if launcher.read_state(comp.name) else []
        report["stopped"] = stopped
        for r in stopped:
            say(_down_line(r), highlight=False, soft_wrap=True)
    report["recordings"] = _recordings(comp, report.get("status_start", []), since_s)
    report["logs"] = str(launcher.composition_dir(comp.name) / "logs")
    report["recorded"] = {}
    for path in report["recordings"]:
        # Read the file back: the demo shows what reached the disk, not what the recorder believes it wrote.
        counts = Counter(m.topic for m in read_messages(path))
        report["recorded"][path] = dict(counts)
        summary = ", ".join(f"{topic} x{n}" for topic, n in sorted(counts.items())) or "no messages"
        say(f"recording: {path} ({summary})", highlight=False, soft_wrap=True)
    say(f"logs: {report['logs']}", highlight=False)
    report["ok"] = not (report["missing_at_start"] or report["missing_at_end"] or report["crashed"])
    if as_json:
        print(json.dumps(report))
    elif report["ok"]:
        console.print("[green]demo ok[/]: every service was live and nothing crashed")
    else:
        problems = report["missing_at_start"] + report["missing_at_end"] + report["crashed"]
        err_console.print(f"[bold red]demo failed[/]: {', '.join(problems)}", highlight=False)
    raise typer.Exit(0 if report["ok"] else 1)
