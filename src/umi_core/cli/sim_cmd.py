"""``umi sim ...``: check the robot model, and drive a running simulator (lockstep steps, perturbations)."""

from __future__ import annotations

import json
from typing import Annotated

import typer
from rich.table import Table

from umi_core import msgs
from umi_core.cli import app
from umi_core.cli.common import ComposeOpt, ConnectOpt, JsonOpt, console, fail, open_bus

sim_app = typer.Typer(help="The simulator: model check, lockstep stepping, perturbations.", no_args_is_help=True)
app.add_typer(sim_app, name="sim")

RobotOpt = Annotated[str | None, typer.Option("--robot", "-r", help="robot id (default: the compose file's)")]


@sim_app.command()
def check(
    backend: Annotated[
        list[str] | None, typer.Option("--backend", "-b", help="mujoco and/or warp (default both)")
    ] = None,
    seconds: Annotated[float, typer.Option(help="length of the stand")] = 10.0,
    device: Annotated[str | None, typer.Option(help="warp device: cuda:0, cpu (default: a GPU if present)")] = None,
    as_json: JsonOpt = False,
) -> None:
    """Total mass, joint count and a stand at the home pose under the default PD, on each backend."""
    try:
        from umi_sim.check import run_check
    except ImportError as exc:
        fail(f"the simulator is not installed ({exc}): pip install -e '.[sim]'")
    backends = backend or ["mujoco", "warp"]
    for b in backends:
        if b not in ("mujoco", "warp"):
            fail(f"unknown backend {b!r}: use mujoco or warp")
    with console.status(f"standing the robot for {seconds:g} s on {', '.join(backends)}"):
        result = run_check(backends, seconds, device=device)
    if as_json:
        print(json.dumps(result))
        return
    table = Table("backend", "device", "mass kg", "joints", "height m", "drift m", "non-foot contacts", "steps/s",
                  title=f"umi sim check: {seconds:g} s stand at the home pose")
    for r in result.values():
        table.add_row(r["backend"], r["device"], f"{r['total_mass_kg']:.3f}", str(r["n_joints"]),
                      f"{r['stand_height_m']:.3f}", f"{r['stand_height_drift_m']:.4f}",
                      ", ".join(r["non_foot_contacts"]) or "none", f"{r['physics_steps_per_s']:.0f}")
    console.print(table)


def _call(name: str, request, compose, connect, robot: str | None):
    from umi_core.bus import QueryError

    bus = open_bus(compose, connect, robot=robot)
    try:
        return bus.call(name, request, timeout_s=30.0)
    except QueryError as exc:
        fail(str(exc))
    finally:
        bus.close()


def _perturb(p: msgs.SimPerturbation, compose, connect, robot) -> None:
    reply = _call("sim/perturb", p, compose, connect, robot)
    if not reply.applied:
        fail(reply.error)
    console.print(f"{p.WhichOneof('kind')} applied at sim time {reply.sim_time_s:.3f} s")


@sim_app.command()
def step(
    steps: Annotated[int, typer.Argument(help="physics steps to advance (lockstep mode)")] = 1,
    robot: RobotOpt = None, compose: ComposeOpt = None, connect: ConnectOpt = None,
) -> None:
    """Advance a lockstep simulator by N physics steps."""
    reply = _call("sim/step", msgs.SimStepRequest(steps=steps), compose, connect, robot)
    console.print(f"sim time {reply.sim_time_s:.3f} s, step {reply.step}")


@sim_app.command()
def push(
    vx: Annotated[float, typer.Option(help="m/s, world x")] = 0.0,
    vy: Annotated[float, typer.Option(help="m/s, world y")] = 0.0,
    vz: Annotated[float, typer.Option(help="m/s, world z")] = 0.0,
    wz: Annotated[float, typer.Option(help="rad/s about world z")] = 0.0,
    robot: RobotOpt = None, compose: ComposeOpt = None, connect: ConnectOpt = None,
) -> None:
    """Kick the base: add this velocity (training pushes up to 1 m/s, 1 rad/s)."""
    p = msgs.SimPerturbation()
    p.push.linear_mps.x, p.push.linear_mps.y, p.push.linear_mps.z = vx, vy, vz
    p.push.angular_radps.z = wz
    _perturb(p, compose, connect, robot)


@sim_app.command()
def payload(
    mass_kg: Annotated[float, typer.Argument(help="kg at the TCP; 0 removes it")],
    robot: RobotOpt = None, compose: ComposeOpt = None, connect: ConnectOpt = None,
) -> None:
    """Hang a payload at the end effector."""
    p = msgs.SimPerturbation()
    p.payload.mass_kg = mass_kg
    _perturb(p, compose, connect, robot)


@sim_app.command()
def friction(
    sliding: Annotated[float, typer.Argument(help="sliding friction of floor and feet")],
    robot: RobotOpt = None, compose: ComposeOpt = None, connect: ConnectOpt = None,
) -> None:
    """Change the floor/foot friction (training randomised 0.1-8)."""
    p = msgs.SimPerturbation()
    p.friction.sliding = sliding
    _perturb(p, compose, connect, robot)


@sim_app.command()
def teleport(
    dx: Annotated[float, typer.Option(help="m")] = 0.0,
    dy: Annotated[float, typer.Option(help="m")] = 0.0,
    dz: Annotated[float, typer.Option(help="m")] = 0.0,
    dyaw: Annotated[float, typer.Option(help="rad")] = 0.0,
    robot: RobotOpt = None, compose: ComposeOpt = None, connect: ConnectOpt = None,
) -> None:
    """Move the robot without moving its task frame: an odometry jump as the controller sees it."""
    p = msgs.SimPerturbation()
    p.teleport.offset_m.x, p.teleport.offset_m.y, p.teleport.offset_m.z = dx, dy, dz
    p.teleport.yaw_rad = dyaw
    _perturb(p, compose, connect, robot)
