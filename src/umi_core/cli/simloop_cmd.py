"""Sim-in-the-loop from the command line: the episode `umi demo` runs on compose/sim.yaml, and
``umi latency-sweep`` (episodes per injected delay on one link, a table and a PNG). See umi_wbc.simloop."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any

import typer
from rich import box
from rich.table import Table

from umi_core import launcher
from umi_core.cli import app
from umi_core.cli.common import JsonOpt, console, err_console, fail
from umi_core.compose import SIM_COMPOSE, SIM_COMPOSE_SHOWN, Compose, ComposeError, load

# --link NAME -> the key expression the delay goes on, and the compose parameter whose modelled latency on that
# link is set to 0 for the sweep (so the swept value is the whole modelled latency there, not an addition).
SWEEP_LINKS: dict[str, tuple[str, str | None]] = {
    "joints/command": ("umi/*/joints/command", "sim.control_latency_s=0"),
    "odom/pose": ("umi/*/odom/pose", "odom.sim.latency_s=0"),
    "ee/trajectory": ("umi/*/ee/trajectory", None),
    "camera": ("umi/*/camera/wrist", None),
}


def is_sim_loop(comp: Compose) -> bool:
    """A composition `umi demo` runs as a sim-in-the-loop episode (else: start, watch, stop)."""
    return {"sim", "wbc", "policy", "recorder"} <= set(comp.services)


def _ok(s: dict[str, Any]) -> tuple[bool, list[str]]:
    problems = []
    if not s.get("tracking_started"):
        problems.append("the WBC never tracked the policy's trajectory")
    if not s.get("policy_done"):
        problems.append("the policy did not finish")
    if s.get("fell"):
        problems.append(f"the robot fell ({s.get('fell_at_s', 0):.1f} s into the trajectory: {s.get('fell_why')})")
    if s.get("crashed"):
        problems.append(f"crashed: {', '.join(s['crashed'])}")
    empty = [k for k, n in s.get("messages", {}).items() if n == 0]
    if empty or s.get("truncated"):
        problems.append(f"the recording is incomplete ({'truncated; ' if s.get('truncated') else ''}"
                        f"no {', '.join(empty) or '-'})")
    return not problems, problems


def demo_episode(compose: Path, out_dir: Path, overrides: list[str], duration_s: float | None, as_json: bool) -> None:
    from umi_wbc.simloop import EpisodeError, finite_or_none, plot_episode, run_episode

    say = err_console.print if as_json else console.print
    if duration_s is not None:
        overrides = [*overrides, f"policy.generate.duration_s={duration_s:g}"]
    try:
        ep = run_episode(compose, out_dir, overrides=overrides, timeout_s=(duration_s or 20.0) + 60.0,
                         log=lambda line: say(line, highlight=False, soft_wrap=True))
    except (EpisodeError, launcher.LaunchError, ComposeError) as exc:
        fail(str(exc), getattr(exc, "exit_code", 1))
    png = plot_episode(ep, out_dir / (ep.recording.stem + ".png"))
    s = ep.summary
    ok, problems = _ok(s)
    report = finite_or_none({**s, "png": str(png), "ok": ok, "problems": problems})
    if as_json:
        print(json.dumps(report))
    else:
        print_episode(s)
        console.print(f"recording: {ep.recording}\nplot: {png}", highlight=False, soft_wrap=True)
        if ok:
            console.print("[green]demo ok[/]: tracked to the end, no fall, recording complete")
        else:
            err_console.print(f"[bold red]demo failed[/]: {'; '.join(problems)}", highlight=False)
    raise typer.Exit(0 if ok else 1)


def print_episode(s: dict[str, Any]) -> None:
    t = Table("tracking", "", box=box.SIMPLE, title="sim-in-the-loop episode")
    t.add_row("position error", f"{s['pos_err_cm']:.2f} cm (p95 {s.get('pos_err_p95_cm', float('nan')):.2f})")
    t.add_row("orientation error", f"{s['orn_err_deg']:.2f} deg")
    t.add_row("fell", f"True: {s['fell_why']}" if s["fell"] else "False")
    t.add_row("tracked", f"{s['tracked_s']:.1f} s of {s['duration_s']:.1f} s up")
    t.add_row("control path (state -> command at the sim)", f"p50 {s['control_path_p50_ms']:.2f} ms, "
              f"p99 {s['control_path_p99_ms']:.2f} ms")
    t.add_row("  ... as this process sees it", f"p50 {s['observer_path_p50_ms']:.2f} ms, "
              f"p99 {s['observer_path_p99_ms']:.2f} ms")
    t.add_row("WBC 50 Hz period jitter p99", f"{s['jitter_p99_ms']:.2f} ms")
    console.print(t)
    lt = Table("link", "Hz", "latency p50 ms", "p99 ms", box=box.SIMPLE, title="per-link latency (publish -> here)")
    for name, v in s["links"].items():
        lt.add_row(name, f"{v['rate_hz']:.1f}", f"{v['latency_p50_ms']:.2f}", f"{v['latency_p99_ms']:.2f}")
    console.print(lt)


ValuesOpt = Annotated[str, typer.Option("--values", help="delays in ms, comma-separated, e.g. 0,5,10,15,20,25,30")]


@app.command("latency-sweep")
def latency_sweep(
    link: Annotated[str, typer.Option("--link", help=f"where the delay goes: {' | '.join(SWEEP_LINKS)}")],
    values: ValuesOpt,
    episodes: Annotated[int, typer.Option("--episodes", min=1, help="sim-in-the-loop episodes per value")] = 1,
    compose: Annotated[Path, typer.Option("--compose", help="the sim-in-the-loop composition",
                                          show_default=SIM_COMPOSE_SHOWN)] = SIM_COMPOSE,
    trajectory_s: Annotated[float, typer.Option("--trajectory-s", help="length of each episode's toss")] = 15.0,
    set_: Annotated[list[str] | None, typer.Option("--set", help="SERVICE.PARAM=VALUE (repeatable)")] = None,
    out: Annotated[Path, typer.Option("--out", help="folder for the table (JSON), the PNG and the recordings")] = Path(
        ".umi/latency-sweep"),
    as_json: JsonOpt = False,
) -> None:
    """Inject a delay on one link of the bus, run sim-in-the-loop episodes per value, tabulate tracking error,
    survival and jitter; writes <out>/<link>.json and <link>.png.

    Each episode uses another toss (policy.generate.seed = episode index), the same ones for every value."""
    from umi_wbc.simloop import EpisodeError, finite_or_none, run_episode

    if link not in SWEEP_LINKS:
        fail(f"--link {link!r} is not one of {', '.join(SWEEP_LINKS)}")
    try:
        delays = [float(v) for v in values.split(",") if v.strip()]
    except ValueError:
        fail(f"--values {values!r} is not a comma-separated list of milliseconds, e.g. 0,5,10")
    if not delays or min(delays) < 0:
        fail("--values needs at least one delay, none negative")
    try:
        comp = load(compose, set_ or [], check_params=False)
    except ComposeError as exc:
        fail(str(exc))
    if not is_sim_loop(comp):
        fail(f"{compose} is not a sim-in-the-loop composition (needs sim, wbc, policy and recorder services)")
    key, zero = SWEEP_LINKS[link]
    say = err_console.print if as_json else console.print
    rows: list[dict[str, Any]] = []
    for d in delays:
        for k in range(episodes):
            overrides = [*(set_ or []), f"policy.generate.seed={k}", f"policy.generate.duration_s={trajectory_s:g}"]
            if zero:
                overrides.append(zero)
            say(f"{link} +{d:g} ms, episode {k + 1}/{episodes}", highlight=False)
            try:
                ep = run_episode(compose, out / "recordings", overrides=overrides,
                                 netem=[f"{key} delay={d:g}ms"] if d > 0 else [], timeout_s=trajectory_s + 60.0)
            except (EpisodeError, launcher.LaunchError, ComposeError) as exc:
                fail(str(exc))
            s = ep.summary
            rows.append({"delay_ms": d, "episode": k, "pos_err_cm": s["pos_err_cm"], "orn_err_deg": s["orn_err_deg"],
                         "survived": not s["fell"] and s["tracking_started"], "jitter_p99_ms": s["jitter_p99_ms"],
                         "control_path_p99_ms": s["control_path_p99_ms"],
                         "link_latency_p50_ms": s["links"].get(link if link != "camera" else "camera/wrist", {}).get(
                             "latency_p50_ms", float("nan")),
                         "recording": str(ep.recording)})
    table = sweep_table(rows)
    out.mkdir(parents=True, exist_ok=True)
    name = link.replace("/", "_")
    result = finite_or_none({"link": link, "key": key, "zeroed": zero, "episodes": episodes,
                             "trajectory_s": trajectory_s, "compose": str(compose), "table": table, "runs": rows})
    (out / f"{name}.json").write_text(json.dumps(result, indent=1))
    png = plot_sweep(table, link, out / f"{name}.png")
    if as_json:
        print(json.dumps(result))
        return
    t = Table("delay ms", "pos err cm", "orn err deg", "survival %", "jitter p99 ms", "link p50 ms", box=box.SIMPLE,
              title=f"latency sweep on {link} ({episodes} episode(s) per value)")
    for r in table:
        t.add_row(f"{r['delay_ms']:g}", f"{r['pos_err_cm']:.2f}", f"{r['orn_err_deg']:.2f}",
                  f"{r['survival_pct']:.0f}", f"{r['jitter_p99_ms']:.2f}", f"{r['link_latency_p50_ms']:.1f}")
    console.print(t)
    console.print(f"table: {out / (name + '.json')}\nplot: {png}", highlight=False)


def sweep_table(rows: list[dict[str, Any]]) -> list[dict[str, float]]:
    """Per delay: means over its episodes (errors over the survivors' and fallen episodes alike)."""
    import numpy as np

    def mean(rs: list[dict[str, Any]], k: str) -> float:
        v = np.asarray([r[k] for r in rs], dtype=float)
        return float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")

    out = []
    for d in sorted({r["delay_ms"] for r in rows}):
        rs = [r for r in rows if r["delay_ms"] == d]
        out.append({"delay_ms": d, "pos_err_cm": mean(rs, "pos_err_cm"), "orn_err_deg": mean(rs, "orn_err_deg"),
                    "survival_pct": 100.0 * sum(r["survived"] for r in rs) / len(rs),
                    "jitter_p99_ms": mean(rs, "jitter_p99_ms"), "control_path_p99_ms": mean(rs, "control_path_p99_ms"),
                    "link_latency_p50_ms": mean(rs, "link_latency_p50_ms"), "episodes": len(rs)})
    return out


def plot_sweep(table: list[dict[str, float]], link: str, png: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = [r["delay_ms"] for r in table]
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    ax[0].plot(d, [r["pos_err_cm"] for r in table], "o-", label="position (cm)")
    ax[0].plot(d, [r["orn_err_deg"] for r in table], "s-", label="orientation (deg)")
    ax[0].set(title="tracking error", xlabel=f"delay on {link} (ms)")
    ax[1].plot(d, [r["survival_pct"] for r in table], "o-")
    ax[1].set(title="survival (%)", xlabel=f"delay on {link} (ms)", ylim=(-5, 105))
    ax[2].plot(d, [r["jitter_p99_ms"] for r in table], "o-")
    ax[2].set(title="WBC period jitter p99 (ms)", xlabel=f"delay on {link} (ms)")
    for a in ax:
        a.grid(alpha=0.3)
    ax[0].legend()
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png
