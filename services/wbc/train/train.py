"""`umi wbc train`: PPO (rsl-rl-lib's OnPolicyRunner) on the WBC environment; resumable; exports the controller.

A run directory holds rsl-rl's checkpoints (model_<it>.pt, resumable with --resume), TensorBoard logs, the
configuration (config.json) and, at the end, the exported controller (controller.pt / .onnx / .json).
"""

from __future__ import annotations

import json
import statistics
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from umi_traj.trajset import TrajectorySet
from umi_wbc.controller import controller_metadata
from umi_wbc.train import dist
from umi_wbc.train.config import Curriculum, RewardTerm, env_config, ppo_config, rewards_with
from umi_wbc.train.env import WbcEnv
from umi_wbc.train.variants import Variant


def _runner_class():
    """rsl-rl's OnPolicyRunner, with the process group that train() made (umi_wbc.train.dist.init): rsl-rl's
    own set-up insists on NCCL and a CUDA device, and the CPU (gloo) path is the one CI can run. One process
    alone: as rsl-rl's."""
    from rsl_rl.runners import OnPolicyRunner

    class Runner(OnPolicyRunner):
        def _configure_multi_gpu(self) -> None:
            r = dist.current()
            self.gpu_world_size, self.is_distributed = r.world_size, r.distributed
            self.gpu_local_rank, self.gpu_global_rank = r.local_rank, r.rank
            self.cfg["multi_gpu"] = ({"global_rank": r.rank, "local_rank": r.local_rank, "world_size": r.world_size}
                                     if r.distributed else None)

    return Runner


def make_env(trajectories: str | Path, variant: Variant, num_envs: int, device: str, seed: int = 0,
             pose_latency_range_s: tuple[float, float] | None = None, curriculum: Curriculum | None = None,
             rewards: dict[str, RewardTerm] | None = None,
             control_latency_range_s: tuple[float, float] | None = None, **env_overrides) -> WbcEnv:
    packed = TrajectorySet.load(trajectories).pack_torch(device)
    cfg = env_config(variant, num_envs=num_envs, seed=seed, **env_overrides)
    cfg.randomisation.pose_latency_range_s = pose_latency_range_s
    cfg.randomisation.control_latency_range_s = control_latency_range_s
    if curriculum is not None:
        cfg.curriculum = curriculum
    if rewards is not None:
        cfg.rewards = rewards
    return WbcEnv(cfg, packed, device=device)


def export_controller(runner, env: WbcEnv, out_dir: Path, env_config: dict | None = None, **provenance) -> Path:
    """TorchScript + ONNX of the actor (observation normaliser included) and the metadata the runtime checks,
    with the knobs it was trained with (``training``: the run's env configuration, ``env_config`` where ``env``
    is not the run's own, its PPO configuration, and the action noise std it ended at), which a warm start from
    it keeps (train's init_from)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    runner.export_policy_to_jit(str(out_dir), "controller.pt")
    try:
        runner.export_policy_to_onnx(str(out_dir), "controller.onnx")
        onnx_ok = True
    except Exception as exc:  # ONNX is a convenience for other runtimes; TorchScript is what umi_wbc loads
        print(f"ONNX export failed ({exc}); controller.pt is complete without it")
        onnx_ok = False
    meta = controller_metadata(
        env.layout, env.spec, policy_dt_s=env.dt, decimation=env.cfg.decimation,
        control_latency_s=env.cfg.control_latency_s, pose_latency_s=env.cfg.pose_latency_s,
        onnx=onnx_ok, **provenance,
        training={"env": env_config or asdict(env.cfg), "ppo": runner.cfg, "action_std": _action_std(runner.alg.actor)})
    (out_dir / "controller.json").write_text(json.dumps(meta, indent=1, default=str))  # as config.json's
    return out_dir


def _action_std(actor) -> float:
    """The Gaussian's std from its parameter (rsl-rl's output_std exists only after a forward pass: a loaded
    checkpoint's actor has not made one), averaged over the joints."""
    dist = actor.distribution
    std = dist.std_param if hasattr(dist, "std_param") else dist.log_std_param.exp()
    return float(std.detach().mean())


class _EpisodeStats:
    """rsl-rl's Logger.process_env_step without its wait for the device in every env step: that one reads the
    finished episodes' returns and lengths to the host (`nonzero`, `.cpu()`) each step, so the host cannot queue
    the next step while the GPU runs this one. Here they go into a ring of the logger's buffer size on the
    device, read once per iteration (flush, before the logger writes its line): the same last-100-episodes mean
    (if more than 100 episodes end in one step, some 100 of them are kept rather than the last 100 in env order)."""

    def __init__(self, logger, device: str):
        self.logger, self.size = logger, logger.rewbuffer.maxlen
        self._process = logger.process_env_step
        self._returns = torch.zeros(self.size + 1, device=device)  # the last slot takes the envs not done
        self._lengths = torch.zeros(self.size + 1, device=device)
        self._count = torch.zeros((), dtype=torch.long, device=device)
        logger.process_env_step = self

    def __call__(self, rewards: torch.Tensor, dones: torch.Tensor, extras: dict,
                 intrinsic_rewards: torch.Tensor | None = None) -> None:
        lg = self.logger
        if lg.writer is None or intrinsic_rewards is not None:  # no writer: nothing to keep; RND: rsl-rl's own
            self._process(rewards, dones, extras, intrinsic_rewards)
            return
        if "episode" in extras:
            lg.ep_extras.append(extras["episode"])
        elif "log" in extras:
            lg.ep_extras.append(extras["log"])
        lg.cur_reward_sum += rewards
        lg.cur_episode_length += 1
        done = dones > 0
        slot = torch.where(done, (self._count + done.cumsum(0) - 1) % self.size, self.size)
        self._returns.scatter_(0, slot, lg.cur_reward_sum)
        self._lengths.scatter_(0, slot, lg.cur_episode_length)
        self._count += done.sum()
        lg.cur_reward_sum.masked_fill_(done, 0.0)
        lg.cur_episode_length.masked_fill_(done, 0.0)

    def flush(self) -> None:
        """The ring into the logger's deques (what its log line and ours read)."""
        n = min(int(self._count), self.size)
        if n:
            for buffer, ring in ((self.logger.rewbuffer, self._returns), (self.logger.lenbuffer, self._lengths)):
                buffer.clear()
                buffer.extend(ring[:n].tolist())


class _IterationLog:
    """One JSON line per PPO iteration in <run>/metrics.jsonl (curves without TensorBoard: umi wbc curves), and
    progress(done, total, pos err, orn err) for the CLI's bar. Hooks rsl-rl's own per-iteration log call."""

    def __init__(self, runner, path: Path | None, total: int, progress=None, rank: dist.Rank | None = None):
        self.runner, self.progress, self.t0 = runner, progress, time.perf_counter()
        # Which process wrote a row: each one's wall_s counts from its own start (metrics_wall_s sums them).
        self.process_start_unix_s = round(time.time(), 3)
        self.rank = rank or dist.Rank()
        self.done, self.total, self.collect_s = 0, total, 0.0
        # The run's env steps before this process's first iteration and per iteration (train() sets them once the
        # run's start is known): each row carries the whole run's count, right across chunks of other sizes.
        self.env_steps_before, self.steps_per_iteration = 0, 0
        self.file = path.open("a") if path is not None else None  # rank 0's alone
        self._log = runner.logger.log
        runner.logger.log = self
        self.episodes = _EpisodeStats(runner.logger, runner.device)

    def __call__(self, *args, **kwargs):
        self.episodes.flush()
        self._log(*args, **kwargs)
        env, lg = self.runner.env, self.runner.logger
        dist.agree_curriculum(env, self.rank)  # every rank, every iteration: one curriculum
        self.done += 1
        self.collect_s += kwargs["collect_time"]
        if self.file is None:
            return
        row = {
            "it": kwargs["it"], "wall_s": round(time.perf_counter() - self.t0, 3),
            "process_start_unix_s": self.process_start_unix_s,
            "env_steps": self.env_steps_before + self.done * self.steps_per_iteration,
            "collect_s": round(kwargs["collect_time"], 4), "learn_s": round(kwargs["learn_time"], 4),
            "mean_reward": statistics.mean(lg.rewbuffer) if lg.rewbuffer else None,
            "mean_episode_s": statistics.mean(lg.lenbuffer) * env.dt if lg.lenbuffer else None,
            "pos_err_m": float(env.err_ema[0]), "orn_err_rad": float(env.err_ema[1]),
            "sigma_pos_m2": env.cfg.curriculum.pos_sigmas_m2[env.sigma_level[0]],
            "sigma_orn_rad": env.cfg.curriculum.orn_sigmas_rad[env.sigma_level[1]],
            "action_std": float(kwargs["action_std"].detach().mean()),
        }
        self.file.write(json.dumps(row) + "\n")
        self.file.flush()
        if self.progress is not None:
            self.progress(self.done, self.total, row["pos_err_m"], row["orn_err_rad"])

    def drop_rows_from(self, first_it: int) -> None:
        """A resumed run goes on from its checkpoint's iteration: rows that a chunk killed after that checkpoint
        wrote for it and later ones go, so the file holds each iteration once (the rows of the run that went on)."""
        if self.file is None:
            return
        path = Path(self.file.name)
        self.file.close()
        kept = [line for line in path.read_text().splitlines() if line.strip() and json.loads(line)["it"] < first_it]
        path.write_text("".join(line + "\n" for line in kept))
        self.file = path.open("a")


def _save_curriculum_with_checkpoints(runner, env: WbcEnv) -> None:
    """rsl-rl's own checkpoints carry no environment state; the sigma curriculum goes into their ``infos``."""
    save = runner.save

    def save_with_curriculum(path: str, infos: dict | None = None) -> None:
        save(path, {**(infos or {}), "curriculum": env.curriculum_state()})

    runner.save = save_with_curriculum


def _one_log_writer_for_all_chunks(runner):
    """rsl-rl's learn() opens a new TensorBoard writer (a new events file) and stores the code state at every
    call, and train() calls it once per chunk of save_interval iterations: a 1351-iteration run left 28 events
    files, 2.3 MB of its 8.2 MB archive. The first chunk's writer serves them all; returns what closes it."""
    lg = runner.logger
    init, stop = lg.init_logging_writer, lg.stop_logging_writer

    def init_once() -> None:
        if lg.writer is None:
            init()

    def close() -> None:
        stop()  # a LogWriter's own end (W&B, Neptune); nothing for TensorBoard's SummaryWriter
        if hasattr(lg.writer, "close"):
            lg.writer.close()

    lg.init_logging_writer, lg.stop_logging_writer = init_once, lambda: None
    return close


@dataclass
class _Knobs:
    """What a run trains with beyond its variant; None: the facts' value, or a resumed run's recorded one."""

    entropy_coef: float | None = None
    init_std: float | None = None
    pose_latency_range_s: tuple[float, float] | None = None
    curriculum: Curriculum | None = None
    rewards: dict[str, RewardTerm] | None = None  # the table --reward overrides apply to (None: the facts')
    control_latency_range_s: tuple[float, float] | None = None
    episode_s: float | None = None

    def fill_from_recorded(self, resume: Path) -> None:
        """A resumed run keeps the knobs that the config.json beside its checkpoint recorded unless they are given
        again: a chunk continued without repeating --entropy-coef would otherwise go on with the default."""
        path = resume.parent / "config.json"
        if path.exists():
            cfg = json.loads(path.read_text())
            self._fill(cfg, cfg["ppo"]["actor"]["distribution_cfg"]["init_std"])

    def fill_from_controller(self, metadata: dict) -> None:
        """A warm start keeps the knobs its controller was trained with (its ``training`` record; a controller
        exported before it had one keeps none) unless they are given again, and starts its action noise at the
        std that run ended at, not at the one that run started from."""
        if "training" in metadata:
            self._fill(metadata["training"], metadata["training"]["action_std"])

    def _fill(self, cfg: dict, init_std: float) -> None:
        """The knobs not given, from a run's recorded configuration; ``init_std``: the noise to start at."""
        if self.entropy_coef is None:
            self.entropy_coef = cfg["ppo"]["algorithm"]["entropy_coef"]
        if self.init_std is None:
            self.init_std = init_std
        for name in ("pose_latency_range_s", "control_latency_range_s"):
            recorded = cfg["env"]["randomisation"].get(name)
            if getattr(self, name) is None and recorded is not None:
                setattr(self, name, tuple(recorded))
        if self.episode_s is None:
            self.episode_s = cfg["env"]["episode_s"]
        if self.curriculum is None:
            self.curriculum = Curriculum(**_tuples(cfg["env"]["curriculum"]))
        if self.rewards is None:
            self.rewards = {name: RewardTerm(t["weight"], _tuples(t["params"]))
                            for name, t in cfg["env"]["rewards"].items()}


def _tuples(recorded: dict) -> dict:
    """A config dataclass's fields as JSON recorded them, with its tuples back from lists."""
    return {k: tuple(v) if isinstance(v, list) else v for k, v in recorded.items()}


def init_actor_from_controller(runner, env: WbcEnv, controller_dir: str | Path) -> None:
    """Warm start: a new run's actor takes an exported controller's weights (its MLP, and its observation
    normaliser where it has one; the action noise is the run's init_std), for training on with other knobs
    where only the controller is at hand (checkpoints are not committed: a lost run goes on from the default).
    The critic starts anew (train's critic_warmup_iterations)."""
    from umi_wbc.controller import load_controller
    from umi_wbc.obs import LayoutMismatch

    controller = load_controller(controller_dir, env.spec, expected=env.layout)  # refuses another layout
    try:
        missing, unexpected = runner.alg.actor.load_state_dict(controller.policy.state_dict(), strict=False)
    except RuntimeError as exc:  # a tensor of another shape
        raise LayoutMismatch(f"{controller_dir}/controller.pt does not fit this run's actor ({exc}); it was "
                             "trained with other hidden sizes") from None
    missing = [k for k in missing if not k.startswith("distribution.")]  # the noise std: not in an export
    if missing or unexpected:
        raise LayoutMismatch(f"{controller_dir}/controller.pt does not fit this run's actor (missing {missing}, "
                             f"unexpected {unexpected}): it was trained with another network")


def _controller_metadata(controller_dir: str | Path) -> dict:
    path = Path(controller_dir) / "controller.json"
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{path} does not exist: --init-from takes a controller directory (umi wbc train "
                                "or umi wbc export writes one)") from None


def _warm_start_record(init_from: str | Path, metadata: dict) -> dict:
    """What a warm-started run's config.json keeps of its controller: what its exports count on from."""
    return {"init_from": str(init_from), **{k: metadata.get(k) for k in ("iterations", "env_steps", "train_wall_s")}}


def _set_actor_frozen(runner, frozen: bool, learning_rate: float) -> None:
    """The critic's warm-up after a warm start: with the actor frozen, PPO's update fits the new critic alone
    (the surrogate loss has no gradient; Adam skips parameters without one). A new critic's values are noise at
    first, and the advantages from them would pull a trained actor anywhere. The KL of a frozen actor is 0, so
    the adaptive schedule raised the learning rate meanwhile: it goes back to the configured one."""
    for param in runner.alg.actor.parameters():
        param.requires_grad_(not frozen)
    if not frozen:
        runner.alg.learning_rate = learning_rate
        for group in runner.alg.optimizer.param_groups:
            group["lr"] = learning_rate


def _earlier_wall_s(resume: str | Path | None) -> float | None:
    """The training time of the chunks before a resumed one (their train_result.json beside the checkpoint), so
    that a controller trained in chunks records the whole of it; 0 for a new run, None where it was not recorded."""
    if resume is None:
        return 0.0
    path = Path(resume).parent / "train_result.json"
    if not path.exists():
        return None
    earlier = json.loads(path.read_text())
    return earlier.get("total_wall_s", earlier.get("wall_s"))


def train(trajectories: str | Path, out_dir: str | Path, variant: Variant = "ours", iterations: int = 1500,
          num_envs: int = 4096, device: str = "cuda:0", seed: int = 0, resume: str | Path | None = None,
          num_steps_per_env: int = 24, fast: bool = True, max_wall_s: float | None = None,
          progress=None, entropy_coef: float | None = None, init_std: float | None = None,
          pose_latency_range_s: tuple[float, float] | None = None, step_graphs: bool = False,
          curriculum: Curriculum | None = None, reward_overrides: tuple[str, ...] = (),
          control_latency_range_s: tuple[float, float] | None = None, episode_s: float | None = None,
          init_from: str | Path | None = None, critic_warmup_iterations: int = 0) -> dict:
    """PPO for `iterations`, or until `max_wall_s` has passed since the call (checked every save_interval
    iterations; the env's creation counts: on a GPU with no kernel cache, its compilation took ~260 s).

    Under torchrun (WORLD_SIZE > 1: `umi wbc train --gpus N`) this process is one rank of a data-parallel run
    (umi_wbc.train.dist): its device, seed and share of `num_envs` follow from its rank; rank 0 writes.
    entropy_coef / init_std: None keeps ppo_config's (the facts') values, or a resumed run's (its config.json
    records what ran).
    pose_latency_range_s: each episode's pose latency drawn from this range (None: the facts' fixed 10 ms).
    control_latency_range_s: each episode's control latency drawn from this range (None: the facts' fixed 20 ms).
    episode_s: a training episode's length (None: EnvConfig's 7 s, or a resumed run's; the evaluation's is 17).
    step_graphs: the env's torch phases as CUDA graphs (WbcEnv.capture_step_graphs; CUDA only).
    curriculum: the sigma levels (None: the facts', or a resumed run's; a resumed run at a level past the end of
    shorter ones goes on at their last).
    reward_overrides: `--reward` texts (config.rewards_with) applied to the facts' table, or a resumed run's.
    init_from: an exported controller's directory: a new run whose actor starts from it (init_actor_from_controller;
    its iterations, env steps and training time count on from the controller's); its first
    critic_warmup_iterations of `iterations` train the new critic alone (_set_actor_frozen)."""
    if init_from is not None and resume is not None:
        raise ValueError("give either resume (a run's checkpoint) or init_from (a controller), not both")
    if critic_warmup_iterations and init_from is None:
        raise ValueError("critic_warmup_iterations is for a warm start (init_from): a resumed run keeps its critic")
    t_call = time.perf_counter()
    rank = dist.current()
    device = dist.rank_device(device, rank)
    dist.init(device, rank)
    local_envs = dist.envs_per_rank(num_envs, rank)
    out_dir = Path(out_dir)
    knobs = _Knobs(entropy_coef, init_std, pose_latency_range_s, curriculum,
                   control_latency_range_s=control_latency_range_s, episode_s=episode_s)
    warm_start = None
    if resume is not None:
        knobs.fill_from_recorded(Path(resume))
    elif init_from is not None:
        warm_start = _controller_metadata(init_from)
        knobs.fill_from_controller(warm_start)
    env = make_env(trajectories, variant, local_envs, device, seed + rank.rank,
                   pose_latency_range_s=knobs.pose_latency_range_s, curriculum=knobs.curriculum,
                   rewards=rewards_with(reward_overrides, knobs.rewards),
                   control_latency_range_s=knobs.control_latency_range_s,
                   **({} if knobs.episode_s is None else {"episode_s": knobs.episode_s}))
    if step_graphs:
        env.capture_step_graphs()
    ppo_knobs = {k: v for k, v in (("entropy_coef", knobs.entropy_coef), ("init_std", knobs.init_std)) if v is not None}
    train_cfg = ppo_config(num_steps_per_env=num_steps_per_env, max_iterations=iterations, fast=fast, **ppo_knobs)
    if rank.main:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "config.json").write_text(json.dumps({
            "variant": variant, "trajectories": str(trajectories), "num_envs": num_envs, "seed": seed,
            "world_size": rank.world_size, "step_graphs": step_graphs, "env": asdict(env.cfg), "ppo": train_cfg,
            **({} if warm_start is None else {"warm_start": _warm_start_record(init_from, warm_start)})},
            indent=1, default=str))
    runner = _runner_class()(env, train_cfg, log_dir=str(out_dir) if rank.main else None, device=device)
    log = _IterationLog(runner, out_dir / "metrics.jsonl" if rank.main else None, iterations, progress, rank)
    _save_curriculum_with_checkpoints(runner, env)
    close_log_writer = _one_log_writer_for_all_chunks(runner)
    _start_from(runner, env, log, device, resume, init_from, warm_start)
    steps_per_iteration = num_steps_per_env * local_envs * rank.world_size
    log.steps_per_iteration = steps_per_iteration
    # Before this process's first iteration: a resumed run's (as its files count them), a warm start's controller's.
    log.env_steps_before = (run_env_steps(Path(resume).parent, runner.current_learning_iteration, steps_per_iteration)
                            if resume is not None else 0 if warm_start is None else warm_start["env_steps"])
    t0 = time.perf_counter()
    done = _learn_in_chunks(runner, train_cfg, iterations, critic_warmup_iterations,
                            None if max_wall_s is None else t_call + max_wall_s, device, rank)
    if log.file is not None:
        log.file.close()
    close_log_writer()
    wall_s = time.perf_counter() - t0
    earlier_wall_s = _earlier_wall_s(resume) if warm_start is None else warm_start.get("train_wall_s")
    total_wall_s = None if earlier_wall_s is None else earlier_wall_s + wall_s
    digests = dist.compare_weights([runner.alg.actor, runner.alg.critic], rank)
    total_iterations = runner.current_learning_iteration
    # env_steps: the whole run's (a resumed run's earlier iterations included, a warm start's controller's;
    # what the controller was trained with); the rates: this process's iterations.
    this_run_steps = done * steps_per_iteration
    env_steps = log.env_steps_before + this_run_steps
    result = {"out_dir": str(out_dir), "variant": variant, "iterations": total_iterations, "this_run_iterations": done,
              "wall_s": wall_s, "total_wall_s": total_wall_s, "env_steps": env_steps,
              "this_run_env_steps": this_run_steps,
              "env_steps_per_s": this_run_steps / wall_s,
              "collect_env_steps_per_s": this_run_steps / max(log.collect_s, 1e-9),
              "pos_err_m": float(env.err_ema[0]), "orn_err_rad": float(env.err_ema[1]),
              "sigma_level": list(env.sigma_level), "device": device, "num_envs": num_envs,
              "world_size": rank.world_size, "envs_per_rank": local_envs, "step_graphs": step_graphs,
              "rank_weight_digests": digests}
    if rank.main:
        export_controller(runner, env, out_dir, variant=variant, iterations=total_iterations,
                          trajectories=str(trajectories), env_steps=env_steps, train_wall_s=total_wall_s,
                          resumed_from=str(resume) if resume is not None else None,
                          **({} if init_from is None else {"init_from": str(init_from),
                                                          "critic_warmup_iterations": critic_warmup_iterations}))
        (out_dir / "train_result.json").write_text(json.dumps(result, indent=1))
    if torch.cuda.is_available():
        torch.cuda.synchronize()
    dist.finish(rank)
    return result


def _start_from(runner, env: WbcEnv, log: _IterationLog, device: str, resume: str | Path | None,
                init_from: str | Path | None, warm_start: dict | None) -> None:
    """Where the run's first iteration starts: a resumed run's checkpoint (its weights, optimiser, curriculum;
    its metrics rows past it dropped), or a warm start's controller (the actor; the iterations count on)."""
    if resume is not None:
        infos = runner.load(str(resume), map_location=device)  # a run may continue on another device
        runner.current_learning_iteration += 1  # rsl-rl stores the last finished iteration
        log.drop_rows_from(runner.current_learning_iteration)
        if infos and "curriculum" in infos:
            env.set_curriculum_state(infos["curriculum"])
    if init_from is not None:
        init_actor_from_controller(runner, env, init_from)
        runner.current_learning_iteration = warm_start["iterations"]  # its checkpoints and rows count on


def _learn_in_chunks(runner, train_cfg: dict, iterations: int, warmup_iterations: int, deadline: float | None,
                     device: str, rank: dist.Rank) -> int:
    """rsl-rl's learn() in chunks of save_interval iterations, so that a wall-clock deadline (perf_counter) ends
    at a checkpoint; the critic's warm-up (its first warmup_iterations, the actor frozen) ends at one too.
    Returns the iterations done."""
    lr = train_cfg["algorithm"]["learning_rate"]
    warmup_left = warmup_iterations
    _set_actor_frozen(runner, warmup_left > 0, lr)
    done = 0
    while done < iterations:
        chunk = min(train_cfg["save_interval"], iterations - done, warmup_left or iterations)
        # Episodes start at random lengths in each process's first chunk, a resumed one too: its envs are new, and
        # all of them in step would start, fall and reset together (the 1500-it H100 run, resumed at 800 without
        # this, shows the mean episode collapse and the error oscillate for ~150 iterations after the resume).
        runner.learn(chunk, init_at_random_ep_len=done == 0)
        runner.current_learning_iteration += 1
        done += chunk
        if warmup_left:
            warmup_left -= chunk
            if not warmup_left:
                _set_actor_frozen(runner, False, lr)
        # The deadline counts from train()'s call, not from here: a budget that left out the env's creation
        # (MuJoCo Warp compiling its kernels) ran a job 260 s past it (the H100 run of 2026-12-24, docs/wbc.md
        # "Trained on version 3").
        if dist.rank0_decides(deadline is not None and time.perf_counter() >= deadline, device, rank):
            break
    return done


def checkpoint_iteration(path: str | Path) -> int:
    """The iteration an rsl-rl checkpoint (model_<it>.pt) was saved after."""
    return int(Path(path).stem.split("_")[-1])


def run_checkpoints(run_dir: str | Path) -> list[Path]:
    """A run's rsl-rl checkpoints, in iteration order (not the names' order: model_1000 < model_950)."""
    return sorted(Path(run_dir).glob("model_*.pt"), key=checkpoint_iteration)


def metrics_wall_s(run_dir: Path, last_it: int) -> float | None:
    """Training time to the end of iteration ``last_it`` from a run's metrics.jsonl, summed over its processes
    (curves.run_wall_s); None where the rows do not reach it."""
    from umi_wbc.train.curves import read_metrics, run_wall_s

    try:
        rows = read_metrics(run_dir)
    except FileNotFoundError:
        return None
    return next((wall_s for row, wall_s in zip(rows, run_wall_s(rows), strict=True) if row["it"] == last_it), None)


def run_env_steps(run_dir: Path, done: int, steps_per_iteration: int, warm_start: dict | None = None) -> int:
    """A run's env steps in its first ``done`` iterations: its metrics.jsonl's row of iteration done - 1 (each row
    counts the whole run's, right across chunks of other numbers of envs or GPUs); in files from before rows
    carried them, the train_result.json of a chunk that ended there; else as if every iteration since the start
    (a warm start's controller: ``warm_start``, config.json's record) had ``steps_per_iteration``."""
    from umi_wbc.train.curves import read_metrics

    try:
        rows = read_metrics(run_dir)
    except FileNotFoundError:
        rows = []
    recorded = [row["env_steps"] for row in rows if row["it"] == done - 1 and "env_steps" in row]
    if recorded:
        return recorded[-1]
    if (result := run_dir / "train_result.json").exists():
        earlier = json.loads(result.read_text())
        if earlier.get("iterations") == done and earlier.get("env_steps") is not None:
            return earlier["env_steps"]
    if warm_start is None:
        return done * steps_per_iteration
    return warm_start["env_steps"] + (done - warm_start["iterations"]) * steps_per_iteration


def export_checkpoint(run_dir: str | Path, checkpoint: str | Path, out_dir: str | Path, device: str = "cpu",
                      trajectories: str | Path | None = None) -> Path:
    """Export a checkpoint of a run (an intermediate one, or a run's last that a killed job did not export) as a
    controller, with the run's config; ``trajectories``: a copy of the run's set where the config's path (on
    the training machine) is not here (only the env's layout is taken from it, not the motions)."""
    from rsl_rl.runners import OnPolicyRunner

    run_dir = Path(run_dir)
    config = json.loads((run_dir / "config.json").read_text())
    env = make_env(trajectories or config["trajectories"], config["variant"], 2, device, config["seed"])
    runner = OnPolicyRunner(env, config["ppo"], log_dir=None, device=device)
    runner.load(str(checkpoint), map_location=device)  # a GPU run's checkpoint exports on a CPU machine too
    done = checkpoint_iteration(checkpoint) + 1
    warm = config.get("warm_start")
    env_steps = run_env_steps(run_dir, done, config["ppo"]["num_steps_per_env"] * config["num_envs"], warm)
    wall_s = metrics_wall_s(run_dir, done - 1)
    if warm is not None:  # a warm start's rows time its own iterations: the controller's training comes first
        wall_s = None if wall_s is None or warm["train_wall_s"] is None else warm["train_wall_s"] + wall_s
    return export_controller(runner, env, Path(out_dir), variant=config["variant"], iterations=done,
                             trajectories=config["trajectories"], checkpoint=str(checkpoint), env_steps=env_steps,
                             env_config=config["env"],  # the env made here has the facts' knobs, not the run's
                             train_wall_s=wall_s, **({} if warm is None else {"init_from": warm["init_from"]}))
