"""One GPU-machine job of issue 4 (the machine lacks typer/pydantic, so the CLI's functions are called directly).

  python tools/device/wbc_job.py main   --budget-s 520   # env bench, train "ours" (time-boxed), eval 500 toss
  python tools/device/wbc_job.py main --resume-from .dev/ours/ours.tgz --no-bench  # continue a returned run
  python tools/device/wbc_job.py main --init-from services/wbc/controllers/default --eval-first \
      services/wbc/controllers/default ...   # a new run from the committed controller (its run's files lost)
  python tools/device/wbc_job.py data; python tools/device/wbc_job.py main --name ent003 --entropy-coef 0.003 \
      --no-bench --no-cache-out > $OUT/ent003.txt 2>&1 &  ... ; wait  # runs of other knobs side by side
  python tools/device/wbc_job.py ablate --iterations N --variants ours,no_preview,...  # equal-budget Table 1
  python tools/device/wbc_job.py data; for v in ours no_preview body_frame random_traj deepwbc; do
      python tools/device/wbc_job.py ablate --no-bench --iterations N --variants $v & done; wait  # side by side
  (then `cd $OUT && tar czf logs.tgz *.txt *.json && rm *.txt *.json`: a call returns at most 8 files)
  python tools/device/wbc_job.py ablate --resume-from .dev/abl/abl_body_frame.tgz --variants body_frame ...
  python tools/device/wbc_job.py --detach --wait-s 400 main ... --budget-s 1000   # one run over two calls:
  python tools/device/wbc_job.py wait --timeout-s 560                             # the next call collects it
  python tools/device/wbc_job.py data; for v in ours no_preview body_frame random_traj deepwbc; do
      python tools/device/wbc_job.py --detach --tag $v ablate --no-bench --variants $v ...; done  # side by side,
  python tools/device/wbc_job.py wait --timeout-s 560    # over several calls: back as one TAG.tar per job

Everything a job makes lands in $OUT: one tar per run (the exported controller, metrics.jsonl, the last
checkpoint, TensorBoard events), the JSON results and the log. The equivalent CLI lines, for a machine with the
full install:  umi traj generate --kind toss --count 1000 --seed 0 -o toss_train.npz
               umi wbc train -t toss_train.npz -o runs/ours --envs 4096 --minutes 7
               umi wbc eval -c runs/ours -t toss_eval.npz --episodes 500 --device cuda:0 --json
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tarfile
import time
from pathlib import Path

T0 = time.perf_counter()
OUT = Path(os.environ.get("OUT", "/tmp/out"))
WORK = Path(os.environ.get("WBC_JOB_WORK", "/tmp/wbc_job"))
# --detach: the job in a process session of its own, which the device machine lets run on after the call
# returns (until the machine goes back); its output goes to a folder of its own here, DETACHED/TAG ($OUT is
# emptied before each command), and `wbc_job.py wait` in a later call waits for it and copies it to that call's
# $OUT. Several detached jobs (--tag) run side by side: variants of the ablation on one GPU.
DETACHED = Path(os.environ.get("WBC_JOB_DETACHED", "/tmp/wbc_job_detached"))
EXIT_FILE = "exit_code"  # written by a detached job as it ends: the wait does not depend on reaping
IS_DETACHED_ENV = "WBC_JOB_IS_DETACHED"  # set for the detached process: it runs the job instead of detaching
# Warp's kernel cache: compiling MuJoCo Warp's kernels takes minutes on a fresh machine. The job leaves the cache
# in $OUT (warp_cache.tgz, if it fits the 16 MiB a returned file may have); a later session carries it back in a
# call of its own before the job's: mkdir -p /tmp/warpcache && tar xzf .dev/warpcache/warp_cache.tgz -C /tmp/warpcache
# (or, recompressed with xz to fit beside the bundle's last part, in the job's call: docs/wbc.md, "Recompressed
# here with xz").
WARP_CACHE = Path(os.environ.setdefault("WARP_CACHE_PATH", "/tmp/warpcache"))
RETURNED_FILE_MAX_B = 16 * 2**20


def log(msg: str) -> None:
    print(f"[{time.perf_counter() - T0:6.1f} s] {msg}", flush=True)


def trajectories(kind: str, count: int, seed: int) -> Path:
    from umi_traj.generators import generate

    path = WORK / f"{kind}_{count}_s{seed}.npz"
    if not path.exists():
        generate(kind, count=count, seed=seed).save(path)
        log(f"generated {path.name}")
    return path


def save_warp_cache() -> None:
    if not WARP_CACHE.is_dir():
        return
    path = OUT / "warp_cache.tgz"
    with tarfile.open(path, "w:gz") as tar:
        tar.add(WARP_CACHE, arcname=".")
    size = path.stat().st_size
    if size > RETURNED_FILE_MAX_B:
        path.unlink()
        log(f"warp kernel cache: {size / 2**20:.1f} MiB compressed, too large to return; not kept")
    else:
        log(f"warp kernel cache: {size / 2**20:.1f} MiB in warp_cache.tgz")


def pack_run(run: Path, name: str) -> None:
    """The run without its intermediate checkpoints (the last one stays, for --resume)."""
    from umi_wbc.train.train import run_checkpoints

    ckpts = run_checkpoints(run)
    keep_ckpt = ckpts[-1] if ckpts else None
    with tarfile.open(OUT / f"{name}.tgz", "w:gz") as tar:
        for p in sorted(run.rglob("*")):
            if p.is_file() and (not p.name.startswith("model_") or p == keep_ckpt):
                tar.add(p, arcname=f"{name}/{p.relative_to(run)}")


def last_checkpoint(run: Path) -> Path:
    from umi_wbc.train.train import run_checkpoints

    ckpts = run_checkpoints(run)
    if not ckpts:
        sys.exit(f"{run} holds no checkpoint (model_N.pt) to continue from")
    return ckpts[-1]


def unpack_run(tgz: str, run: Path) -> None:
    """A machine can be taken back mid-call: a run's tgz from an earlier call (pack_run), carried to a fresh
    machine, continues there, under this run's name (a run of other knobs may branch off another's tgz)."""
    with tarfile.open(tgz) as tar:
        names = {m.name.split("/", 1)[0] for m in tar.getmembers()}
        if len(names) != 1:
            sys.exit(f"{tgz} holds {sorted(names)}: a run's tgz (pack_run) holds one folder")

        def renamed(member: tarfile.TarInfo, path: str) -> tarfile.TarInfo | None:
            rest = member.name.split("/", 1)[1:]
            return tarfile.data_filter(member.replace(name="/".join([run.name, *rest])), path)

        tar.extractall(WORK, filter=renamed)
    log(f"unpacked {tgz} ({names.pop()}) into {run}")


def env_bench(envs: int, timeout_s: float) -> dict:
    """The env-vs-bare bench in its own process; a bench that does not finish in timeout_s (on a fresh machine it
    compiles Warp's kernels first: 2026-12-14 it had not finished in 240 s) is reported and the job goes on."""
    try:
        out = subprocess.run(
            [sys.executable, "-m", "umi_wbc.train.bench", "--envs", str(envs), "--seconds", "5"],
            capture_output=True,
            text=True,
            timeout=timeout_s,
        )
    except subprocess.TimeoutExpired as exc:
        phases = exc.stderr.decode() if isinstance(exc.stderr, bytes) else (exc.stderr or "")
        log(f"env bench: not done in {timeout_s:.0f} s; where it stood:\n{phases[-2000:]}")
        return {"error": f"not done in {timeout_s:.0f} s", "stderr_tail": phases[-1000:]}
    if out.returncode != 0:
        log(f"env bench failed: {out.stderr[-2000:]}")
        return {"error": out.stderr[-500:]}
    return json.loads(out.stdout.strip().splitlines()[-1])


def train_and_eval(
    variant: str,
    train_traj: Path,
    eval_traj: Path,
    run: Path,
    iterations: int,
    max_wall_s: float | None,
    episodes: int,
    resume: Path | None = None,
    init_from: str | None = None,
) -> dict:
    from umi_wbc.train.eval import evaluate
    from umi_wbc.train.train import train

    log(f"train {variant}: {iterations} it max, {max_wall_s} s max, on {train_traj.name}")
    result = train(
        train_traj,
        run,
        variant=variant,
        iterations=iterations,
        num_envs=ARGS.envs,
        device=ARGS.device,
        max_wall_s=max_wall_s,
        resume=resume,
        entropy_coef=ARGS.entropy_coef,
        init_std=ARGS.init_std,
        pose_latency_range_s=ARGS.pose_latency_range_s,
        control_latency_range_s=ARGS.control_latency_range_s,
        episode_s=ARGS.train_episode_s,
        step_graphs=ARGS.step_graphs,
        curriculum=ARGS.curriculum,
        reward_overrides=tuple(ARGS.reward),
        init_from=init_from,
        critic_warmup_iterations=ARGS.critic_warmup_it if init_from else 0,
    )
    log(f"trained {variant}: {json.dumps(result)}")
    t = time.perf_counter()
    ev = evaluate(run, eval_traj, episodes=episodes, device=ARGS.device, episode_s=ARGS.episode_s)
    ev["eval_wall_s"] = time.perf_counter() - t
    ev["variant"] = variant
    ev["train_result"] = result  # beside the eval's own "train" (the controller's recorded training)
    log(f"eval {variant}: {json.dumps(ev)}")
    (run / "eval_toss.json").write_text(json.dumps(ev, indent=1))
    return ev


def main(args) -> None:
    import torch

    gpu = torch.cuda.get_device_name() if torch.cuda.is_available() else "cpu"
    log(f"gpu: {gpu}")
    toss_train = trajectories("toss", args.traj_count, 0)
    toss_eval = trajectories("toss", args.episodes, 1)
    results: dict = {"gpu": gpu}
    if args.bench:
        # At most a third of the budget: training is what the budget is for.
        results["env_bench"] = env_bench(args.envs, timeout_s=min(240.0, args.budget_s / 3))
        log(f"env bench: {json.dumps(results['env_bench'])}")
        (OUT / "env_bench.json").write_text(json.dumps(results["env_bench"], indent=1))
    if args.eval_first:
        # A committed controller on this GPU before the run, beside which the run's own evaluation reads: the same
        # machine, set and protocol. First, so that it is there if the budget cuts the rest short.
        from umi_wbc.train.eval import evaluate

        t = time.perf_counter()
        results["eval_first"] = evaluate(args.eval_first, toss_eval, episodes=args.episodes, device=args.device,
                                         episode_s=args.episode_s)
        results["eval_first"]["eval_wall_s"] = time.perf_counter() - t
        log(f"eval {args.eval_first}: {json.dumps(results['eval_first'])}")
        (OUT / "eval_first.json").write_text(json.dumps(results["eval_first"], indent=1))
    run = WORK / args.name
    if args.resume_from:
        unpack_run(args.resume_from, run)
    resume = last_checkpoint(run) if args.resume or args.resume_from else None
    left = args.budget_s - (time.perf_counter() - T0) - args.reserve_s
    results["ours"] = train_and_eval("ours", toss_train, toss_eval, run, args.iterations, left, args.episodes, resume,
                                     init_from=args.init_from)
    results["knobs"] = {"envs": args.envs, "entropy_coef": args.entropy_coef, "init_std": args.init_std,
                        "pose_latency_ms": args.pose_latency_ms, "control_latency_ms": args.control_latency_ms,
                        "train_episode_s": args.train_episode_s, "step_graphs": args.step_graphs,
                        "pos_curriculum": args.pos_curriculum, "orn_curriculum": args.orn_curriculum,
                        "reward": args.reward, "init_from": args.init_from,
                        "critic_warmup_it": args.critic_warmup_it if args.init_from else None}
    pack_run(run, args.name)
    (OUT / ("main.json" if args.name == "ours" else f"main_{args.name}.json")).write_text(json.dumps(results, indent=1))


def data(args) -> tuple[Path, Path, Path]:
    """The trajectory files every job reads; written once, before variants train side by side."""
    return (trajectories("toss", args.traj_count, 0), trajectories("toss", args.episodes, 1),
            trajectories("random", max(1, args.traj_count // 3), 0))


def ablate(args) -> None:
    toss_train, toss_eval, random_train = data(args)
    rows = {}
    if args.bench:
        rows["env_bench"] = env_bench(args.envs, timeout_s=240.0)
        log(f"env bench: {json.dumps(rows['env_bench'])}")
    if args.ours_run:
        # "ours" at the same budget: the main run's checkpoint after the same number of iterations.
        from umi_wbc.train.eval import evaluate
        from umi_wbc.train.train import export_checkpoint

        ckpt = Path(args.ours_run) / f"model_{args.iterations - 1}.pt"
        ctrl = export_checkpoint(args.ours_run, ckpt, WORK / "abl_ours", device=args.device)
        rows["ours"] = evaluate(ctrl, toss_eval, episodes=args.episodes, device=args.device,
                                episode_s=args.episode_s)
        log(f"eval ours@{args.iterations}: {json.dumps(rows['ours'])}")
    for variant in args.variants.split(","):
        if variant == "ours" and args.ours_run:
            continue  # taken from the main run above
        train_traj = random_train if variant in ("random_traj", "deepwbc") else toss_train
        run = WORK / f"abl_{variant}"
        resume = None
        if args.resume_from:
            unpack_run(args.resume_from, run)
            resume = last_checkpoint(run)
        rows[variant] = train_and_eval(variant, train_traj, toss_eval, run, args.iterations, args.max_wall_s,
                                       args.episodes, resume)
        # One file per variant: variants may train in processes side by side (one GPU is far from busy with one:
        # the env and PPO are launch-bound), each writing its own; the combined file only where this process
        # trains several (side by side, each would overwrite the others'). `umi wbc table` reads either.
        (OUT / f"ablation_{variant}.json").write_text(json.dumps(rows[variant], indent=1))
        if len(rows) > 1:
            (OUT / "ablation.json").write_text(json.dumps(rows, indent=1))
        pack_run(run, f"abl_{variant}")


def detach(argv: list[str], wait_s: float, tag: str) -> int:
    """Start this job again (the same arguments; the environment tells it it is the detached one) in its own
    process session writing to DETACHED/tag; wait up to wait_s for it (0: return at once). One run longer than a
    call (docs/wbc.md)."""
    folder = DETACHED / tag
    if folder.exists():
        shutil.rmtree(folder)
    (folder / "out").mkdir(parents=True)
    with (folder / "job.log").open("w") as log_file:
        proc = subprocess.Popen([sys.executable, __file__, *argv], stdout=log_file, stderr=subprocess.STDOUT,
                                start_new_session=True,
                                env={**os.environ, "OUT": str(folder / "out"), IS_DETACHED_ENV: "1"})
    log(f"detached pid {proc.pid} as {tag}: {' '.join(argv)}; log {folder / 'job.log'}")
    return wait_for_detached(wait_s, [tag], copy=False)


def wait_for_detached(timeout_s: float, tags: list[str] | None = None, copy: bool = True) -> int:
    """Wait up to timeout_s for detached jobs (tags; None: every one started on this machine) to end; copy their
    output and logs to $OUT (copy=True): one job's files as they are, several jobs' as one TAG.tar each (a call
    returns at most eight files). Exit code: 75 (EX_TEMPFAIL) while any runs, else the first non-zero of theirs."""
    if tags is None:
        tags = sorted(log_path.parent.name for log_path in DETACHED.glob("*/job.log"))
    missing = [tag for tag in tags if not (DETACHED / tag / "job.log").exists()]
    if missing or not tags:
        sys.exit(f"no detached job {' '.join(missing)} in {DETACHED}: start one with wbc_job.py --detach ...")
    jobs = [DETACHED / tag for tag in tags]
    deadline = time.monotonic() + timeout_s
    while not all((job / "out" / EXIT_FILE).exists() for job in jobs) and time.monotonic() < deadline:
        time.sleep(2.0)
    codes = []
    for job in jobs:
        exit_file = job / "out" / EXIT_FILE
        codes.append(int(exit_file.read_text()) if exit_file.exists() else None)
        if copy:
            _collect(job, single=len(jobs) == 1)
        tail = (job / "job.log").read_text(errors="replace").splitlines()[-3:]
        state = "still running" if codes[-1] is None else f"ended, exit code {codes[-1]}"
        log(f"{job.name}: {state}; log ends:\n" + "\n".join(tail))
    if None in codes:
        return 75
    return next((code for code in codes if code != 0), 0)


def _collect(job: Path, single: bool) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    files = [path for path in (job / "out").iterdir() if path.is_file()] + [job / "job.log"]
    if single:
        for path in files:
            shutil.copy2(path, OUT / path.name)
        return
    with tarfile.open(OUT / f"{job.name}.tar", "w") as tar:  # its tgz inside is compressed already
        for path in files:
            tar.add(path, arcname=f"{job.name}/{path.name}")


if __name__ == "__main__":
    from umi_wbc.train.config import FACTS_ENTROPY_COEF, FACTS_INIT_STD

    p = argparse.ArgumentParser()
    p.add_argument("--detach", action="store_true",
                   help="run the job in a process session of its own that outlives the call (then: wait)")
    p.add_argument("--wait-s", type=float, default=0.0, help="with --detach: wait this long for it first")
    p.add_argument("--tag", default="job", help="with --detach: the detached job's name, for several side by side")
    sub = p.add_subparsers(dest="job", required=True)
    w = sub.add_parser("wait", help="wait for a --detach job, copy its output and log to $OUT")
    w.add_argument("--timeout-s", type=float, default=540.0)
    w.add_argument("--tag", dest="wait_tag", help="the detached job to wait for (default: every one)")
    m = sub.add_parser("main")
    m.add_argument("--budget-s", type=float, default=520.0, help="the whole job, bench and eval included")
    m.add_argument("--reserve-s", type=float, default=60.0, help="kept for export, eval and packing")
    m.add_argument("--iterations", type=int, default=3000,
                   help="PPO iterations in this call (a resumed run: this many more than its checkpoint)")
    m.add_argument("--resume", action="store_true", help="continue /tmp/wbc_job/NAME from its last checkpoint")
    m.add_argument("--resume-from", help="a NAME.tgz of an earlier call (carried from another machine): continue it")
    m.add_argument("--init-from", help="a controller directory (the tree's default): a new run's actor from it")
    m.add_argument("--critic-warmup-it", type=int, default=50,
                   help="with --init-from: the first iterations train the new critic alone")
    m.add_argument("--eval-first", help="a controller directory to evaluate on this GPU before training")
    m.add_argument("--no-bench", dest="bench", action="store_false")
    m.add_argument("--name", default="ours",
                   help="the run's name (its folder, tgz and main_NAME.json): runs of other knobs side by side")
    m.add_argument("--no-cache-out", dest="cache_out", action="store_false",
                   help="do not return the kernel cache (runs side by side would write the one file at once)")
    a = sub.add_parser("ablate")
    a.add_argument("--iterations", type=int, required=True)
    a.add_argument("--variants", default="ours,no_preview,body_frame,random_traj,deepwbc")
    a.add_argument("--ours-run", help="take the ours row from this run's checkpoint at --iterations")
    a.add_argument("--resume-from", help="abl_VARIANT.tgz of an earlier call: continue it (one variant only)")
    a.add_argument("--max-wall-s", type=float, help="a guard on each variant's training time (iterations first)")
    a.add_argument("--no-bench", dest="bench", action="store_false")
    d = sub.add_parser("data", help="write the trajectory files only (before variants start side by side)")
    for q in (m, a, d):
        q.add_argument("--envs", type=int, default=4096)
        q.add_argument("--device", default="cuda:0")
        q.add_argument("--episodes", type=int, default=500)
        q.add_argument("--episode-s", type=float, default=17.0, help="the evaluation's episode length")
        q.add_argument("--train-episode-s", type=float,
                       help="a training episode's length (default: the env's 7 s, or a resumed run's)")
        q.add_argument("--traj-count", type=int, default=1000)
        q.add_argument("--entropy-coef", type=float,
                       help=f"PPO entropy bonus (default: the facts' {FACTS_ENTROPY_COEF})")
        q.add_argument("--init-std", type=float,
                       help=f"starting action noise std (default: the facts' {FACTS_INIT_STD})")
        q.add_argument("--pose-latency-ms", help="LO,HI: pose latency per episode in training (default: fixed 10)")
        q.add_argument("--control-latency-ms",
                       help="LO,HI: control latency per episode in training (default: fixed 20)")
        q.add_argument("--step-graphs", action="store_true", help="the env's torch phases as CUDA graphs")
        q.add_argument("--pos-curriculum", help="SIGMA:BELOW,...: position sigma levels (default: the facts')")
        q.add_argument("--orn-curriculum", help="SIGMA:BELOW,...: orientation sigma levels (default: the facts')")
        q.add_argument("--reward", action="append", default=[],
                       help="NAME=WEIGHT or NAME.PARAM=VALUE: a reward term's weight or parameter (repeatable)")
    args = ARGS = p.parse_args()
    if args.job == "wait":
        sys.exit(wait_for_detached(args.timeout_s, None if args.wait_tag is None else [args.wait_tag]))
    # Checked before anything runs: a bad range found at training time would have spent the bench and the data.
    from umi_wbc.train.config import curriculum_from_text, latency_range_from_ms, rewards_with

    try:
        args.pose_latency_range_s = latency_range_from_ms(args.pose_latency_ms)
        args.control_latency_range_s = latency_range_from_ms(args.control_latency_ms, "--control-latency-ms")
        args.curriculum = curriculum_from_text(args.pos_curriculum, args.orn_curriculum)
        rewards_with(args.reward)
    except ValueError as exc:
        p.error(str(exc))
    if args.job == "main" and args.init_from and (args.resume or args.resume_from):
        p.error("--init-from starts a new run from a controller; --resume / --resume-from continue one: give one")
    if args.job == "ablate" and args.resume_from and "," in args.variants:
        p.error("--resume-from continues one variant's run: give one --variants name")
    if args.detach and not os.environ.get(IS_DETACHED_ENV):
        sys.exit(detach(sys.argv[1:], args.wait_s, args.tag))
    WORK.mkdir(parents=True, exist_ok=True)
    OUT.mkdir(parents=True, exist_ok=True)
    exit_code = "1"
    try:
        log(f"warp kernel cache {WARP_CACHE}: {'present' if WARP_CACHE.is_dir() else 'empty'} at start")
        {"main": main, "ablate": ablate, "data": data}[args.job](args)
        # Not from one-variant ablate processes: those run side by side and would write the one file at once.
        if (args.job == "main" and args.cache_out) or (args.job == "ablate" and "," in args.variants):
            save_warp_cache()
        log("done")
        exit_code = "0"
    finally:
        if os.environ.get(IS_DETACHED_ENV):
            (OUT / EXIT_FILE).write_text(exit_code)
