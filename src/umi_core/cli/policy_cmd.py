"""``umi policy ...``: the diffusion policy's checkpoints (UMI's .ckpt format)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from umi_core.cli import app
from umi_core.cli.common import ComposeOpt, ConnectOpt, JsonOpt, console, fail, open_bus

policy_app = typer.Typer(help="Policy servers (list, use, status) and the diffusion policy (checkpoints, training).",
                         no_args_is_help=True)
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


@policy_app.command()
def train(
    dataset: Annotated[Path, typer.Argument(help="a UMI dataset.zarr.zip")],
    out: Annotated[Path, typer.Option("--out", "-o", help="run directory (latest.ckpt, metrics.jsonl)")] = Path(
        "runs/policy"),
    task: Annotated[str, typer.Option(help="horizons, output steps and rate from the paper's table: toss, push, cup")]
    = "toss",
    cameras: Annotated[str, typer.Option(help="camera keys, comma-separated; '' for a low-dim-only policy")]
    = "camera0_rgb",
    encoder: Annotated[str, typer.Option(help="timm model name of the camera encoder, or small_cnn (built in, needs "
                                         "no timm)")] = (
        "vit_base_patch16_clip_224.openai"),
    encoder_weights: Annotated[Path | None, typer.Option(help="local pretrained weights (nothing is downloaded)")]
    = None,
    down_dims: Annotated[str, typer.Option(help="the U-Net's channels per level (UMI: 256,512,1024)")]
    = "256,512,1024",
    steps: Annotated[int, typer.Option(help="optimiser steps")] = 10000,
    batch_size: int = 64,
    lr: float = 3e-4,
    device: Annotated[str, typer.Option(help="cuda:0 or cpu")] = "cuda:0",
    minutes: Annotated[float | None, typer.Option(help="stop after this wall-clock time")] = None,
    seed: int = 0,
    action_rotation: Annotated[str, typer.Option(help="the action's 6D rotation: 'identity' (UMI) or 'range' "
                                                 "(bounded to the demonstrated rotations)")] = "identity",
    workers: Annotated[int, typer.Option(min=0, help="data-loader processes decoding the images (0: none)")] = 0,
    augment: Annotated[bool, typer.Option(help="UMI's image augmentation: random crop (0.95) and colour jitter in "
                                               "training, the centre crop at inference")] = True,
    resume: Annotated[bool, typer.Option(help="continue --out's latest.ckpt (weights, optimiser, EMA, step) up to "
                                              "--steps; give the options of its first run")] = False,
    init_from: Annotated[Path | None, typer.Option(help="start a new run from this checkpoint's weights (a "
                                                   "fine-tune; same model options; the normaliser is refitted)")]
    = None,
    as_json: JsonOpt = False,
) -> None:
    """Train the diffusion policy (UMI's recipe) and write a UMI-format checkpoint."""
    try:
        from umi_policy.diffusion import PolicyConfigError
        from umi_policy.tasks import TASKS
        from umi_policy.train import train as run_train
        from umi_traj.replay_buffer import ReplayBufferError
    except ImportError as exc:
        fail(f"training the policy needs the policy extra, and timm for cameras (pip install -e '.[desktop]'): {exc}")
    if task not in TASKS:
        fail(f"unknown task {task!r}: use one of {', '.join(TASKS)}")
    cams = tuple(c for c in cameras.split(",") if c)
    try:
        dims = tuple(int(d) for d in down_dims.split(","))
    except ValueError:
        fail(f"--down-dims {down_dims!r}: give integers separated by commas, e.g. 256,512,1024")
    overrides = {"encoder": encoder, "encoder_weights": str(encoder_weights) if encoder_weights else None,
                 "down_dims": dims}
    try:
        with console.status("training...") if not as_json else _nothing():
            result = run_train(dataset, out, task=task, cameras=cams, steps=steps, batch_size=batch_size, lr=lr,
                               device=device, seed=seed, max_wall_s=minutes * 60 if minutes else None,
                               model_overrides=overrides, action_rotation=action_rotation, num_workers=workers,
                               augment=augment, resume=resume, init_from=init_from)
    except (PolicyConfigError, ReplayBufferError, ValueError) as exc:
        fail(str(exc))
    if as_json:
        print(json.dumps(result))
    else:
        console.print(f"{result['steps']} steps in {result['wall_s']:.0f} s; validation loss "
                      f"{result['final_val_loss']}; checkpoint {result['checkpoint']}")


@policy_app.command("eval")
def eval_open_loop(
    checkpoint: Annotated[Path, typer.Argument(help="a UMI checkpoint (.ckpt)")],
    dataset: Annotated[Path, typer.Argument(help="a UMI dataset.zarr.zip")],
    episodes: Annotated[str, typer.Option(help="'val' (training's validation split), 'all', or e.g. 30-35")] = "val",
    samples: Annotated[int, typer.Option(min=1, help="samples spread over those episodes")] = 256,
    ema: Annotated[bool, typer.Option(help="the EMA weights (what a server runs) or the raw ones")] = True,
    device: Annotated[str, typer.Option(help="cpu or cuda:0")] = "cpu",
    as_json: JsonOpt = False,
) -> None:
    """Open-loop errors of a checkpoint on demonstrations: the chunk it samples from each recorded observation
    against the demonstrated one, over the steps a server executes (position cm, orientation deg, gripper mm;
    step 0's position error goes to 0 as the policy learns), beside the errors of holding the current pose."""
    try:
        from umi_policy.evaluate import evaluate_checkpoint
        from umi_policy.umi_ckpt import CheckpointError
        from umi_traj.replay_buffer import ReplayBufferError
    except ImportError as exc:
        fail(f"evaluating a policy needs the policy extra (pip install -e '.[desktop]'): {exc}")
    try:
        r = evaluate_checkpoint(checkpoint, dataset, episodes=episodes, samples=samples, ema=ema, device=device)
    except (CheckpointError, ReplayBufferError, ValueError) as exc:
        fail(str(exc))
    if as_json:
        print(json.dumps(r))
        return
    console.print(f"{r['samples']} samples of episodes {r['episodes'][0]}-{r['episodes'][-1]}, {r['executed_steps']} "
                  f"executed steps, {r['weights']} weights: position {r['pos_err_m'] * 100:.2f} cm (step 0: "
                  f"{r['first_step_pos_err_m'] * 100:.2f} cm), orientation {r['orn_err_deg']:.2f} deg, gripper "
                  f"{r['width_err_m'] * 1000:.1f} mm; holding the pose instead: {r['hold_pos_err_m'] * 100:.2f} cm, "
                  f"{r['hold_orn_err_deg']:.2f} deg")


def _nothing():
    import contextlib

    return contextlib.nullcontext()


@policy_app.command()
def demos(
    out: Annotated[Path, typer.Option("--out", "-o", help="the dataset.zarr.zip to write")],
    kind: Annotated[str, typer.Option(help="toss, pick, push or reorient (umi traj generate's kinds)")] = "toss",
    count: Annotated[int, typer.Option(help="demonstrations")] = 10,
    seed: int = 0,
    image_px: Annotated[int, typer.Option(help="square image size (UMI: 224)")] = 224,
    duration: Annotated[float | None, typer.Option(help="seconds per demonstration (default: the motion's own)")]
    = None,
    workers: Annotated[int, typer.Option(min=1, help="processes rendering and encoding (e.g. the CPU count)")] = 1,
) -> None:
    """Simulated demonstrations in UMI's dataset format: scripted motions seen from the wrist camera in our
    scene (rendered headless), for running the policy pipeline end to end."""
    from rich.progress import Progress

    try:
        from umi_policy.sim_demos import generate_demos
    except ImportError as exc:
        fail(f"rendering demonstrations needs the sim and train extras (pip install -e '.[sim,train]'): {exc}")
    if kind not in ("toss", "pick", "push", "reorient"):
        fail(f"unknown kind {kind!r}: use toss, pick, push or reorient")
    if count < 1 or image_px < 8:
        fail("--count must be at least 1 and --image-px at least 8")
    with Progress(console=console, transient=True) as bar:
        job = bar.add_task(f"rendering {count} {kind} demonstrations", total=count)
        try:
            path = generate_demos(kind, count, out, seed=seed, image_px=image_px, duration_s=duration,
                                  workers=workers, progress=lambda done, _total: bar.update(job, completed=done))
        except (ValueError, RuntimeError) as exc:
            fail(str(exc).splitlines()[0])
    console.print(f"wrote {count} demonstrations to {path}")


RobotOpt = Annotated[str | None, typer.Option("--robot", "-r", help="robot id (default: the compose file's)")]


@policy_app.command("list")
def list_servers(
    compose: ComposeOpt = None, connect: ConnectOpt = None, robot: RobotOpt = None,
    wait: Annotated[float, typer.Option(help="seconds to collect announcements")] = 1.5,
    as_json: JsonOpt = False,
) -> None:
    """The policy servers alive now (liveliness) with what they announce (policy/info)."""
    import time

    from rich.table import Table

    from umi_core.streams import POLICY_TOKEN

    bus = open_bus(compose, connect, robot=robot)
    try:
        infos: dict[str, object] = {}
        bus.subscriber("policy/info", lambda m: infos.__setitem__(m.name, m), name="*")
        prefix = POLICY_TOKEN.format(name="")
        live = sorted(str(r.ok.key_expr)[len(prefix):] for r in
                      bus.session.liveliness().get(POLICY_TOKEN.format(name="*"), timeout=wait) if r.ok is not None)
        time.sleep(max(0.0, wait - 0.2))
    finally:
        bus.close()
    rows = [{"name": n, **({"host": i.host, "task": i.task, "frequency_hz": i.frequency_hz,
                           "output_steps": i.output_steps, "executed_steps": i.executed_steps, "ready": i.ready,
                           "checkpoint_sha256": i.checkpoint_sha256} if (i := infos.get(n)) is not None else {})}
            for n in live]
    if as_json:
        print(json.dumps(rows))
        return
    if not rows:
        console.print("no policy server is alive")
        return
    table = Table("name", "host", "task", "Hz", "steps (out/exec)", "ready", "checkpoint")
    for r in rows:
        table.add_row(r["name"], r.get("host", "?"), r.get("task", "?"), f"{r.get('frequency_hz', 0):g}",
                      f"{r.get('output_steps', '?')}/{r.get('executed_steps', '?')}", str(r.get("ready", "?")),
                      (r.get("checkpoint_sha256") or "-")[:12])
    console.print(table)


def _select(name: str, compose, connect, robot):
    from umi_core import msgs
    from umi_core.bus import QueryError

    bus = open_bus(compose, connect, robot=robot)
    try:
        return bus.call("wbc/policy", msgs.PolicySelect(name=name), timeout_s=5.0)
    except QueryError as exc:
        fail(f"{exc} (the WBC answers umi policy use/status)")
    finally:
        bus.close()


def _selection_json(r) -> dict:
    return {"selected": r.selected, "previous": r.previous, "accepted": r.accepted, "reason": r.reason,
            "live": list(r.live), "fallback": r.fallback}


@policy_app.command()
def use(
    name: Annotated[str, typer.Argument(help="the policy server to follow (umi policy list)")],
    compose: ComposeOpt = None, connect: ConnectOpt = None, robot: RobotOpt = None, as_json: JsonOpt = False,
) -> None:
    """Make the robot's WBC follow this policy server from now on (its next chunk is blended in)."""
    r = _select(name, compose, connect, robot)
    if as_json:
        print(json.dumps(_selection_json(r)))
    if not r.accepted:
        fail(r.reason)
    if not as_json:
        console.print(f"following {r.selected} (was {r.previous or 'any'})")


@policy_app.command()
def status(
    compose: ComposeOpt = None, connect: ConnectOpt = None, robot: RobotOpt = None, as_json: JsonOpt = False,
) -> None:
    """Which policy server the robot follows, its fallback, and the servers alive."""
    r = _select("", compose, connect, robot)
    if as_json:
        print(json.dumps(_selection_json(r)))
        return
    console.print(f"following {r.selected or 'any server'}; fallback {r.fallback or 'none'}; alive: "
                  f"{', '.join(r.live) or 'none'}")
