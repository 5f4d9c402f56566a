"""``umi wbc ...``: train the whole-body controller (MuJoCo Warp + rsl-rl) and export it."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer

from umi_core.cli import app
from umi_core.cli.common import JsonOpt, console, fail
from umi_wbc.train.config import (
    FACTS_ENTROPY_COEF,
    FACTS_INIT_STD,
    curriculum_from_text,
    latency_range_from_ms,
    rewards_with,
)
from umi_wbc.train.variants import VARIANTS

wbc_app = typer.Typer(help="The whole-body controller: training and export.", no_args_is_help=True)
app.add_typer(wbc_app, name="wbc")


@wbc_app.command()
def train(
    trajectories: Annotated[Path, typer.Option("--trajectories", "-t", help="trajectory set (.npz, umi traj)")],
    out: Annotated[Path, typer.Option("--out", "-o", help="run directory")] = Path("runs/wbc"),
    variant: Annotated[str, typer.Option(help=f"one of {', '.join(VARIANTS)} (paper Table 1)")] = "ours",
    iterations: Annotated[int, typer.Option(min=1, help="PPO iterations (with --resume: this many more)")] = 1500,
    envs: Annotated[int, typer.Option(min=1, help="parallel environments")] = 4096,
    device: Annotated[str, typer.Option(help="cuda:0 or cpu")] = "cuda:0",
    steps_per_env: Annotated[int, typer.Option(min=1, help="rollout length per iteration")] = 24,
    seed: int = 0,
    resume: Annotated[Path | None, typer.Option(help="an rsl-rl checkpoint (model_<it>.pt) to continue")] = None,
    init_from: Annotated[Path | None, typer.Option(help="an exported controller's directory: a new run whose "
                                                        "actor starts from it (a new critic)")] = None,
    critic_warmup: Annotated[int, typer.Option(min=0, help="with --init-from: the first iterations train the "
                                                           "new critic alone")] = 50,
    minutes: Annotated[float | None, typer.Option(help="stop at the first checkpoint after this wall-clock time "
                                                       "(from the start, the env's creation included)")] = None,
    gpus: Annotated[int, typer.Option(min=1, help="ranks on this host, one per GPU (with --device cpu: gloo "
                                                  "processes); --envs is their total")] = 1,
    entropy_coef: Annotated[float | None, typer.Option(min=0.0, help="PPO entropy bonus (default: the facts' "
                                                                      f"{FACTS_ENTROPY_COEF})")] = None,
    init_std: Annotated[float | None, typer.Option(min=1e-3, help="starting action noise std (default: the "
                                                                  f"facts' {FACTS_INIT_STD})")] = None,
    pose_latency_ms: Annotated[str | None, typer.Option(help="LO,HI: each episode's pose latency drawn from "
                                                             "this range, ms (default: the facts' fixed 10)")]
    = None,
    control_latency_ms: Annotated[str | None, typer.Option(help="LO,HI: each episode's control latency drawn "
                                                                "from this range, ms (default: the facts' fixed "
                                                                "20)")] = None,
    episode_s: Annotated[float | None, typer.Option(min=0.1, help="a training episode's length, s (default: 7, "
                                                                 "or a resumed run's; the evaluation's is 17)")]
    = None,
    pos_curriculum: Annotated[str | None, typer.Option(help="SIGMA:BELOW,...: the position sigma levels (m^2), "
                                                            "each entered when the error EMA (m) is below BELOW "
                                                            "(default: the facts')")] = None,
    orn_curriculum: Annotated[str | None, typer.Option(help="SIGMA:BELOW,...: the orientation sigma levels (rad; "
                                                            "default: the facts')")] = None,
    reward: Annotated[list[str] | None, typer.Option(help="NAME=WEIGHT or NAME.PARAM=VALUE: one reward term's "
                                                          "weight or parameter (repeatable; docs/wbc.md)")] = None,
    step_graphs: Annotated[bool, typer.Option("--step-graphs", help="the env's torch work as CUDA graphs (CUDA "
                                                                    "only; docs/wbc.md)")] = False,
    as_json: JsonOpt = False,
) -> None:
    """Train with PPO; writes checkpoints, TensorBoard logs and the exported controller to --out."""
    if variant not in VARIANTS:
        fail(f"unknown variant {variant!r}: use one of {', '.join(VARIANTS)}")
    # The checks of the arguments come before the imports below (torch, MuJoCo Warp: seconds): refused at once.
    if envs % gpus:
        fail(f"--envs {envs} does not split evenly over {gpus} ranks: give a multiple of {gpus}")
    if init_from is not None and resume is not None:
        fail("--resume continues a run, --init-from starts one from a controller: give one of them")
    if step_graphs and not device.startswith("cuda"):
        fail(f"--step-graphs are CUDA graphs: use a --device cuda:N, or leave them off on {device}")
    try:
        pose_latency_range_s = latency_range_from_ms(pose_latency_ms)
        control_latency_range_s = latency_range_from_ms(control_latency_ms, "--control-latency-ms")
        curriculum = curriculum_from_text(pos_curriculum, orn_curriculum)
        if reward:  # checks the texts (imports torch: only when given)
            rewards_with(reward)
    except ValueError as exc:
        fail(str(exc))
    try:
        from umi_wbc.train import dist
        from umi_wbc.train.train import train as run_train
    except ImportError as exc:
        fail(f"training needs the sim and train extras ({exc}): pip install -e '.[sim,train]'")
    rank = dist.current()
    if gpus > 1 and not rank.distributed:
        # This process starts the ranks; each runs this same command line, and under torchrun's environment
        # (rank.distributed) trains instead of launching.
        try:
            code = dist.launch(gpus, device, sys.argv[1:])
        except ValueError as exc:
            fail(str(exc))
        raise typer.Exit(code)
    as_json = as_json or not rank.main  # one progress bar: rank 0's
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from umi_traj.trajset import TrajectoryFormatError
    from umi_wbc.obs import LayoutMismatch

    columns = (TextColumn("[progress.description]{task.description}"), BarColumn(),
               TextColumn("{task.completed}/{task.total} it"), TimeElapsedColumn(), TimeRemainingColumn(),
               TextColumn("{task.fields[errors]}"))
    try:
        with Progress(*columns, console=console, disable=as_json) as bar:
            task = bar.add_task(f"training {variant}", total=iterations, errors="")

            def progress(done: int, total: int, pos_err_m: float, orn_err_rad: float) -> None:
                bar.update(task, completed=done, total=total,
                           errors=f"pos err {pos_err_m * 100:.1f} cm, orn err {orn_err_rad:.2f} rad")

            result = run_train(trajectories, out, variant=variant, iterations=iterations, num_envs=envs,
                               device=device, seed=seed, resume=resume, num_steps_per_env=steps_per_env,
                               max_wall_s=None if minutes is None else minutes * 60.0,
                               progress=progress, entropy_coef=entropy_coef, init_std=init_std,
                               pose_latency_range_s=pose_latency_range_s, step_graphs=step_graphs,
                               curriculum=curriculum, reward_overrides=tuple(reward or ()),
                               control_latency_range_s=control_latency_range_s, episode_s=episode_s,
                               init_from=init_from, critic_warmup_iterations=critic_warmup if init_from else 0)
    except (TrajectoryFormatError, LayoutMismatch, FileNotFoundError) as exc:
        fail(str(exc))
    if not rank.main:
        return
    if as_json:
        print(json.dumps(result))
    else:
        console.print(f"trained {result['iterations']} iterations in {result['wall_s']:.0f} s "
                      f"({result['env_steps_per_s']:.0f} env steps/s); controller in {result['out_dir']}")


@wbc_app.command()
def export(
    run: Annotated[Path, typer.Argument(help="run directory (umi wbc train --out): its config.json and metrics")],
    checkpoint: Annotated[Path | None, typer.Option("--checkpoint", "-c", help="one of its model_<it>.pt "
                                                    "(default: the last)")] = None,
    out: Annotated[Path, typer.Option("--out", "-o", help="controller directory to write")] = Path("controller"),
    trajectories: Annotated[Path | None, typer.Option("--trajectories", "-t", help="a trajectory set, where the "
                                                      "run's own (its config's path) is not on this machine")]
    = None,
) -> None:
    """Export a run's checkpoint as a controller (TorchScript + ONNX + metadata), e.g. a GPU run's on a CPU."""
    if not (run / "config.json").is_file():
        fail(f"{run} holds no config.json: give a run directory that umi wbc train wrote")
    from umi_wbc.train.train import export_checkpoint, run_checkpoints

    if checkpoint is None:
        found = run_checkpoints(run)
        if not found:
            fail(f"{run} holds no model_<it>.pt checkpoint: train first, or give --checkpoint")
        checkpoint = found[-1]
    if not checkpoint.is_file():
        fail(f"{checkpoint}: no such checkpoint")
    run_set = Path(json.loads((run / "config.json").read_text())["trajectories"])
    if trajectories is None and not run_set.is_file():
        fail(f"the run's trajectories {run_set} are not on this machine: give a copy (or a set of the same kind) "
             "with --trajectories")
    path = export_checkpoint(run, checkpoint, out, trajectories=trajectories)
    meta = json.loads((path / "controller.json").read_text())
    wall = "" if meta["train_wall_s"] is None else f", trained {meta['train_wall_s']:.0f} s"
    console.print(f"wrote {path}: {meta['iterations']} iterations, {meta['env_steps']} env steps{wall}")


@wbc_app.command("eval")
def evaluate(
    checkpoint: Annotated[Path, typer.Option("--checkpoint", "-c", help="exported controller directory")],
    trajectories: Annotated[Path, typer.Option("--trajectories", "-t", help="trajectory set (.npz)")],
    episodes: Annotated[int, typer.Option(min=1, help="episodes, run in parallel")] = 500,
    device: Annotated[str, typer.Option(help="cpu or cuda:0")] = "cpu",
    seconds: Annotated[float, typer.Option(min=0.1, help="episode length (paper: 17 s)")] = 17.0,
    seed: int = 1,
    randomise: Annotated[bool, typer.Option("--randomise/--nominal", help="the paper's domain randomisation, or "
                                            "the nominal robot (the controller's own precision)")] = True,
    action_noise_std: Annotated[float, typer.Option(min=0.0, help="Gaussian noise of this std on every action "
                                                    "(action units), as in training's rollouts; 0: the mean, as "
                                                    "deployed")] = 0.0,
    as_json: JsonOpt = False,
) -> None:
    """Paper protocol: pos err (cm), orn err (deg), survival (%), power (W)."""
    try:
        from umi_wbc.train.eval import evaluate as run_eval
    except ImportError as exc:
        fail(f"evaluation needs the sim and train extras ({exc}): pip install -e '.[sim,train]'")
    from umi_traj.trajset import TrajectoryFormatError
    from umi_wbc.obs import LayoutMismatch

    try:
        from rich.progress import Progress

        with Progress(console=console, transient=True, disable=as_json) as bar:
            task = bar.add_task(f"{episodes} episodes", total=None)
            result = run_eval(checkpoint, trajectories, episodes=episodes, device=device, seed=seed,
                              episode_s=seconds, randomise=randomise, action_noise_std=action_noise_std,
                              progress=lambda k, n: bar.update(task, completed=k, total=n))
    except (TrajectoryFormatError, LayoutMismatch, FileNotFoundError) as exc:
        fail(str(exc))
    if as_json:
        print(json.dumps(result))
        return
    console.print(f"pos err {result['pos_err_cm']:.2f} cm, orn err {result['orn_err_deg']:.2f} deg, survival "
                  f"{result['survival_pct']:.1f} %, power {result['power_w']:.0f} W over {episodes} episodes")
    bands = ", ".join(f"{band} m/s {b['pos_err_cm']:.2f} cm ({b['steps_pct']:.0f} % of steps)"
                      for band, b in result["pos_err_cm_by_target_speed"].items() if b["pos_err_cm"] is not None)
    bias = ", ".join(f"{v:+.2f}" for v in result["pos_bias_cm"])
    console.print(f"pos err by target speed: {bands}; mean offset TCP - target (x, y, z) {bias} cm")
    settled = result["settled"]
    if settled["pos_err_cm"] is not None:
        offset = ", ".join(f"{v:+.2f}" for v in settled["pos_bias_cm"])
        console.print(f"settled (the target still from -0.1 to +1 s, {settled['steps_pct']:.0f} % of steps): pos err "
                      f"{settled['pos_err_cm']:.2f} cm, mean offset {offset} cm")


@wbc_app.command()
def curves(
    runs: Annotated[list[Path], typer.Argument(help="run directories (umi wbc train --out); label = folder name")],
    out: Annotated[Path, typer.Option("--out", "-o", help="PNG to write")] = Path("wbc_curves.png"),
    wall_clock: Annotated[bool, typer.Option(help="x axis in seconds instead of iterations")] = False,
) -> None:
    """Plot training curves (return, tracking errors, episode length) of one or more runs into one PNG."""
    from umi_wbc.train.curves import plot_curves

    labels = {r.name: r for r in runs}
    if len(labels) != len(runs):
        fail("two runs share a folder name; give runs in differently named folders")
    try:
        path = plot_curves(labels, out, x="wall_s" if wall_clock else "it")
    except FileNotFoundError as exc:
        fail(str(exc))
    console.print(f"wrote {path}")


@wbc_app.command()
def table(
    sources: Annotated[list[Path], typer.Argument(help="run directories (their eval_toss.json) or eval JSON files "
                                                       "(one evaluation, or name -> evaluation as wbc_job writes)")],
    as_markdown: Annotated[bool, typer.Option("--markdown", help="a Markdown table (for docs/)")] = False,
    as_json: JsonOpt = False,
) -> None:
    """Evaluations side by side, in the paper's Table 1 order: pos err, orn err, survival, power, iterations."""
    from umi_wbc.train.table import COLUMNS, TableError, cells, markdown, read_rows

    try:
        rows = read_rows(sources)
    except TableError as exc:
        fail(str(exc))
    if as_json:
        print(json.dumps(rows))
    elif as_markdown:
        print(markdown(rows))
    else:
        from rich.table import Table

        t = Table(*COLUMNS)
        for r in rows:
            t.add_row(*cells(r))
        console.print(t)
