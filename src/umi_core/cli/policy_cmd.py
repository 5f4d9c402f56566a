"""``umi policy ...``: the diffusion policy's checkpoints (UMI's .ckpt format)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from umi_core.cli import app
from umi_core.cli.common import JsonOpt, console, fail

policy_app = typer.Typer(help="The diffusion policy: checkpoints.", no_args_is_help=True)
app.add_typer(policy_app, name="policy")


@policy_app.command()
def inspect(
    checkpoint: Annotated[Path, typer.Argument(help="a UMI checkpoint (.ckpt)")],
    as_json: JsonOpt = False,
) -> None:
    """What a checkpoint holds: encoder, observation and action horizons, action dimension, parameters. Reads
    the file without running its pickled code (and without hydra or dill)."""
    try:
        from umi_policy.umi_ckpt import CheckpointError, read_checkpoint
    except ImportError as exc:
        fail(f"reading policy checkpoints needs the policy extra (pip install -e '.[policy]'): {exc}")
    try:
        summary = read_checkpoint(checkpoint).summary()
    except CheckpointError as exc:
        fail(str(exc))
    if as_json:
        print(json.dumps(summary))
        return
    p = summary["parameters"]
    console.print(f"[bold]{summary['path']}[/] ({summary['format']}, weights: {summary['weights']})")
    cams = ", ".join(summary["cameras"]) or "none"
    console.print(f"encoder      {summary['encoder'] or '-'}  cameras: {cams}  image horizon: "
                  f"{summary['image_horizon'] or '-'}  {summary['image_size_px'] or '-'} px")
    for key, d in summary["low_dim_obs"].items():
        console.print(f"low-dim      {key}: {d['dim']} x {d['horizon']} steps")
    console.print(f"action       {summary['action_dim']} values x {summary['action_horizon']} steps, "
                  f"{summary['num_inference_steps']} DDIM steps, U-Net {summary['down_dims']}")
    console.print(f"parameters   encoder {p['obs_encoder'] / 1e6:.2f} M + U-Net {p['model'] / 1e6:.2f} M = "
                  f"{p['total'] / 1e6:.2f} M")
