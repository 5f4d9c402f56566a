"""Issue 6 item 3 on the GPU machine: simulated demonstrations rendered there, the diffusion policy trained on them.

    python tools/device/policy_train_job.py [--kind toss] [--count 64] [--image-px 224] [--encoder resnet18]
                                            [--minutes 5] [--render-workers 14] [--load-workers 12]

= the CLI lines (the machine lacks typer, so their functions are called directly):
    umi policy demos -o demos.zarr.zip --kind toss --count 64 --image-px 224 --workers 14
    umi policy train demos.zarr.zip -o run --task toss --encoder resnet18 --device cuda:0 --minutes 5 --workers 12

writes $OUT/policy_train.json (the demos' size and rendering time, the training result, the loss curve) and
$OUT/metrics.jsonl. The checkpoint stays on the machine (UMI's U-Net alone is 340 MB); `--return-checkpoint`
brings a serving copy back (EMA weights in fp16, in parts of 15 MiB: `cat policy.ckpt.* > policy.ckpt`; the
CPU-trained blind toss checkpoint went from 74 MB to 9.4 MB and `umi policy eval` read the same errors from it).
Rendering needs EGL there: the job tries it first and says so if it does not work (it did not on 2026-12-13;
with the GL loaders carried, `.dev/gl` from tools/device/policy_carry.sh unpacked by `for f in .dev/gl/*.deb; do
dpkg -x $f /; done; ldconfig` at the start of the call, the probe rendered on an H100 on 2026-12-23);
`--demos PATH` trains on a dataset carried there instead (the image size is the dataset's). Rendered here for that:
    umi policy demos -o .dev/demos/toss96_36.zarr.zip --kind toss --count 36 --image-px 96 --workers 2
(56 MiB: under a call's 64 MiB carry; .dev/ is git-ignored), carried in a call of its own before the bundle's:
    carry [".dev/demos"]:  mkdir -p /tmp/demos && cp .dev/demos/*.zarr.zip /tmp/demos/
then, after the bundle and the wheels: python tools/device/policy_train_job.py --demos /tmp/demos/toss96_36.zarr.zip
Wheels: diffusers and what it needs, and for reading the dataset zarr 2, numcodecs, imagecodecs (JPEG-XL),
asciitree, fasteners, and numcodecs' deprecated + wrapt (without deprecated the dataset does not open there: found
on 2026-12-14), all cp312 at the .venv's versions: `bash tools/device/policy_carry.sh` fetches them into .dev/whl/
(and renders the toss demonstrations, split in 40 MiB parts, into .dev/dpart0/, .dev/dpart1/, ...), carried in one
call: python3 -m pip install -q --no-index --no-deps --target /tmp/site2 .dev/whl/*.whl, then
PYTHONPATH=/tmp/site2:/tmp/site.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from egl import egl_renders  # tools/device/egl.py, beside this script

PART_BYTES = 15 * 2**20  # a file back from the machine may have 16 MiB


def return_checkpoint(ckpt_path: Path, out: Path) -> dict:
    """A serving copy of a training checkpoint, small enough to come back: the EMA weights only (under both of
    UMI's names, stored once), floating tensors in fp16 except the normaliser's, no optimiser; split in parts."""
    import torch
    from omegaconf import OmegaConf

    from umi_policy.umi_ckpt import read_checkpoint

    ckpt = read_checkpoint(ckpt_path)  # the project's reader: weights only, no pickled code runs
    ema = ckpt.state_dict(ema=True)
    slim = {k: v.half() if v.is_floating_point() and not k.startswith("normalizer.") else v for k, v in ema.items()}
    whole = out / "policy.ckpt.whole"
    # UMI's layout, as umi_ckpt.save_checkpoint writes it (which takes a policy, not a state dict).
    torch.save({"cfg": OmegaConf.create(ckpt.cfg), "state_dicts": {"model": slim, "ema_model": slim},
                "pickles": {}}, whole)
    data = whole.read_bytes()
    whole.unlink()
    parts = []
    for k in range(0, len(data), PART_BYTES):
        part = out / f"policy.ckpt.{k // PART_BYTES:03d}"
        part.write_bytes(data[k:k + PART_BYTES])
        parts.append(part.name)
    return {"bytes": len(data), "parts": parts, "weights": "ema, fp16 (normaliser fp32)"}


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--kind", default="toss")
    p.add_argument("--count", type=int, default=64)
    p.add_argument("--image-px", type=int, default=224)
    p.add_argument("--duration-s", type=float, default=None,
                   help="every demonstration this long: a shorter motion holds its last pose (a rest the policy "
                        "learns to stay in), as `umi policy demos --duration`")
    p.add_argument("--task", default="toss")
    p.add_argument("--encoder", default="resnet18")
    p.add_argument("--minutes", type=float, default=5.0)
    p.add_argument("--steps", type=int, default=100000, help="the cosine schedule's length; --minutes stops first")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--lr", type=float, default=3e-4, help="UMI's; 1e-3 learnt faster in short runs (docs/policy.md)")
    p.add_argument("--render-workers", type=int, default=14)
    p.add_argument("--load-workers", type=int, default=12)
    p.add_argument("--device", default="cuda:0", help="cpu: a smoke run of this job on the CPU VM")
    p.add_argument("--down-dims", default="256,512,1024", help="the U-Net's channels per level (UMI's default)")
    p.add_argument("--resume", action="store_true",
                   help="continue this machine's run (/tmp/policy_train_job/run) from its latest.ckpt, e.g. in the "
                        "next call while the machine is warm; give the same options and --steps")
    p.add_argument("--init-from", type=Path,
                   help="a new run from this checkpoint's weights (a fine-tune, e.g. a returned policy.ckpt carried "
                        "there; the same --encoder, --down-dims and image size)")
    p.add_argument("--no-augment", dest="augment", action="store_false",
                   help="without UMI's random crop and colour jitter")
    p.add_argument("--return-checkpoint", action="store_true",
                   help="also write the EMA weights in fp16 (the normaliser in fp32) to $OUT as policy.ckpt.000, "
                        ".001, ... (parts under the 16 MiB a returned file may have); here: cat policy.ckpt.* > "
                        "policy.ckpt")
    p.add_argument("--demos", type=Path, help="a dataset.zarr.zip carried there (e.g. rendered on the CPU VM "
                                               "with umi policy demos): no rendering on that machine")
    args = p.parse_args()
    out = Path(os.environ.get("OUT", "/tmp/out"))
    work = Path("/tmp/policy_train_job")
    out.mkdir(parents=True, exist_ok=True)
    work.mkdir(parents=True, exist_ok=True)
    result: dict = {"command": "python tools/device/policy_train_job.py " + " ".join(sys.argv[1:])}

    def save() -> None:
        (out / "policy_train.json").write_text(json.dumps(result, indent=1))

    if args.demos is not None and not args.demos.is_file():
        result["error"] = f"--demos {args.demos}: no such file (carry it in a call of its own and copy it there)"
        save()
        raise SystemExit(result["error"])
    ok, why = (True, "") if args.demos else egl_renders()
    if not ok:
        result["error"] = f"MuJoCo cannot render with EGL on this machine: {why}"
        save()
        raise SystemExit(result["error"])
    held = "" if args.duration_s is None else f"_{args.duration_s:g}s"
    demos = args.demos or work / f"{args.kind}_{args.count}_{args.image_px}px{held}.zarr.zip"
    t = time.perf_counter()
    if not demos.exists():
        # Only for rendering: MuJoCo opens its GL backend at import (tools/device/setup.sh says glfw for the
        # training jobs, which render nothing), and a carried dataset needs no MuJoCo at all.
        os.environ["MUJOCO_GL"] = "egl"
        from umi_policy.sim_demos import generate_demos

        generate_demos(args.kind, args.count, demos, image_px=args.image_px, duration_s=args.duration_s,
                       workers=args.render_workers)
    result["demos"] = {"path": str(demos), "bytes": demos.stat().st_size, "carried": args.demos is not None}
    if args.demos is None:
        result["demos"].update(count=args.count, image_px=args.image_px, duration_s=args.duration_s,
                               render_wall_s=time.perf_counter() - t, render_workers=args.render_workers)
    print(json.dumps(result["demos"]), flush=True)
    save()

    import torch

    from umi_policy.train import train

    result["gpu"] = torch.cuda.get_device_name() if args.device.startswith("cuda") else None
    run = work / "run"
    result["train"] = train(demos, run, task=args.task, cameras=("camera0_rgb",), steps=args.steps,
                            batch_size=args.batch_size, lr=args.lr, device=args.device, max_wall_s=args.minutes * 60,
                            model_overrides={"encoder": args.encoder,
                                             "down_dims": tuple(int(d) for d in args.down_dims.split(","))},
                            num_workers=args.load_workers, augment=args.augment, resume=args.resume,
                            init_from=args.init_from)
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    result["curve"] = {"first": rows[0], "last": rows[-1], "steps_per_s": rows[-1]["step"] / rows[-1]["wall_s"]}
    (out / "metrics.jsonl").write_text((run / "metrics.jsonl").read_text())
    if args.return_checkpoint:
        result["returned_checkpoint"] = return_checkpoint(Path(result["train"]["checkpoint"]), out)
    save()
    print(json.dumps({k: result[k] for k in ("train", "curve")}), flush=True)
