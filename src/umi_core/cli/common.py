"""What every CLI command shares: joining the bus as a client, printing errors as one sentence."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Annotated, NoReturn

import typer
from rich.console import Console

from umi_core.bus import DEFAULT_ENDPOINT, Bus, zenoh_config
from umi_core.compose import ComposeError, load
from umi_core.netem import Netem, NetemRule, parse_rules

console = Console()
# soft_wrap: an error is one sentence on one line, also in logs and when piped.
err_console = Console(stderr=True, soft_wrap=True)

ComposeOpt = Annotated[
    Path | None,
    typer.Option("--compose", "-c", help="join the network of this compose file (default: $UMI_COMPOSE)"),
]
ConnectOpt = Annotated[
    list[str] | None,
    typer.Option("--connect", "-e", help=f"Zenoh endpoint to connect to (default: $UMI_CONNECT or {DEFAULT_ENDPOINT})"),
]
HostOpt = Annotated[str | None, typer.Option("--host", help="host of the compose file this command runs on")]
NetemOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--netem", help="inject latency on what this command publishes: 'KEY delay=20ms jitter=2ms drop=0.01'"
    ),
]
JsonOpt = Annotated[bool, typer.Option("--json", help="print one JSON object instead of a table")]


def fail(message: str, code: int = 2) -> NoReturn:
    err_console.print(f"[bold red]error:[/] {message}", highlight=False)
    raise typer.Exit(code)


def netem_rules(specs: list[str] | None) -> list[NetemRule]:
    try:
        return [r for spec in specs or [] for r in parse_rules(spec)]
    except ValueError as exc:
        fail(str(exc).splitlines()[0])


def open_bus(
    compose: Path | None = None,
    connect: list[str] | None = None,
    *,
    host: str | None = None,
    source: str = "umi-cli",
    netem: list[NetemRule] | None = None,
    robot: str | None = None,
) -> Bus:
    """Join the bus as a Zenoh client: through the compose file's router (or its host's endpoints), or
    --connect / $UMI_CONNECT / the default local router."""
    compose = compose or (Path(os.environ["UMI_COMPOSE"]) if os.environ.get("UMI_COMPOSE") else None)
    rules = list(netem or [])
    if connect is None and os.environ.get("UMI_CONNECT"):
        connect = os.environ["UMI_CONNECT"].split(",")
    if compose is not None and connect is None:
        try:
            comp = load(compose, check_params=False)
        except ComposeError as exc:
            fail(str(exc))
        robot = robot or comp.robot
        rules = comp.netem + rules
        if comp.network.router is not None:
            connect = [e.replace("0.0.0.0", "127.0.0.1") for e in comp.network.router.listen]
        else:
            net = comp.network.hosts[host] if host else next(iter(comp.network.hosts.values()))
            connect = net.connect
    connect = connect or [DEFAULT_ENDPOINT]
    try:
        return Bus(
            zenoh_config(mode="client", connect=connect),
            robot=robot or "*",
            source=source,
            netem=Netem.from_env(rules),
        )
    except Exception as exc:  # zenoh raises ZError with a multi-line text ending in Rust source locations
        reason = re.sub(r"\s+at /\S+", "", str(exc).splitlines()[0]).strip()
        fail(
            f"cannot join the bus at {', '.join(connect)} ({reason}): start it with `umi up COMPOSE` or pass --connect"
        )
