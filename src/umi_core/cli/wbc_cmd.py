"""``umi wbc ...``: train the whole-body controller (MuJoCo Warp + rsl-rl) and export it."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from umi_core.cli import app
from umi_core.cli.common import JsonOpt, console, fail

wbc_app = typer.Typer(help="The whole-body controller: training and export.", no_args_is_help=True)
app.add_typer(wbc_app, name="wbc")

VARIANTS = ("ours", "no_preview", "body_frame", "random_traj", "deepwbc")


@wbc_app.command()
def train(
    trajectories: Annotated[Path, typer.Option("--trajectories", "-t", help="trajectory set (.npz, umi traj)")],
    out: Annotated[Path, typer.Option("--out", "-o", help="run directory")] = Path("runs/wbc"),
    variant: Annotated[str, typer.Option(help=f"one of {', '.join(VARIANTS)} (paper Table 1)")] = "ours",
    iterations: Annotated[int, typer.Option(help="PPO iterations")] = 1500,
    envs: Annotated[int, typer.Option(help="parallel environments")] = 4096,
    device: Annotated[str, typer.Option(help="cuda:0 or cpu")] = "cuda:0",
    steps_per_env: Annotated[int, typer.Option(help="rollout length per iteration")] = 24,
    seed: int = 0,
    resume: Annotated[Path | None, typer.Option(help="an rsl-rl checkpoint (model_<it>.pt) to continue")] = None,
    as_json: JsonOpt = False,
) -> None:
    """Train with PPO; writes checkpoints, TensorBoard logs and the exported controller to --out."""
    if variant not in VARIANTS:
        fail(f"unknown variant {variant!r}: use one of {', '.join(VARIANTS)}")
    try:
        from umi_wbc.train.train import train as run_train
    except ImportError as exc:
        fail(f"training needs the sim and train extras ({exc}): pip install -e '.[sim,train]'")
    from umi_traj.trajset import TrajectoryFormatError

    try:
        result = run_train(trajectories, out, variant=variant, iterations=iterations, num_envs=envs, device=device,
                           seed=seed, resume=resume, num_steps_per_env=steps_per_env)
    except TrajectoryFormatError as exc:
        fail(str(exc))
    if as_json:
        print(json.dumps(result))
    else:
        console.print(f"trained {result['iterations']} iterations in {result['wall_s']:.0f} s "
                      f"({result['env_steps_per_s']:.0f} env steps/s); controller in {result['out_dir']}")
