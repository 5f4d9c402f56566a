"""The ``umi`` command line. Each group of commands lives in its own module and registers itself here."""

from __future__ import annotations

import typer

from umi_core.logutil import setup_logging

app = typer.Typer(
    name="umi",
    help="UMI on Legs: start, watch, record and measure the services of the system.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def main() -> None:
    setup_logging("WARNING")
    # Imported here so that `umi --help` lists every group; each module adds its commands to `app`.
    from umi_core.cli import (  # noqa: F401
        bench_cmd,
        launch_cmd,  # noqa: F401
        odom_cmd,  # noqa: F401
        policy_cmd,  # noqa: F401
        record_cmd,  # noqa: F401
        sim_cmd,  # noqa: F401
        simloop_cmd,  # noqa: F401
        topic,
        traj_cmd,  # noqa: F401
        wbc_cmd,  # noqa: F401
    )

    app()
