"""Training configuration: the tables of facts/wbc-training.md as data, made by functions (a fresh copy per run).

Reward terms are (name -> weight, function, params), reviewable line by line against the paper's table; the
functions live in terms.py. ``variant`` selects one of the paper's ablations (Table 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from umi_wbc.train.variants import Variant


@dataclass
class RewardTerm:
    weight: float
    params: dict = field(default_factory=dict)


def reward_table() -> dict[str, RewardTerm]:
    """facts/wbc-training.md "Rewards"; every term is multiplied by the policy dt, the total clipped at >= 0."""
    return {
        "pose_reaching": RewardTerm(4.0),  # code: exp(-e_pos^2 / s_pos) * exp(-e_orn / s_orn), sigmas by curriculum
        "joint_limit": RewardTerm(-10.0, {"soft_ratio": 0.9}),  # linear beyond 90 % of the range
        "joint_acc": RewardTerm(-2.5e-7),  # sum acc^2
        "joint_torque": RewardTerm(-1e-4),  # sum tau^2
        "root_height": RewardTerm(-1.0, {"target_m": 0.35}),  # paper -1 (code -0.5); (z - 0.35)^2
        "collision": RewardTerm(-1.0, {"threshold_n": 0.1}),  # non-foot links in contact
        "action_rate": RewardTerm(-0.01),  # paper -0.01 (code -0.05)
        "body_ee_alignment": RewardTerm(-1.0, {"joints": ("joint1", "joint5")}),  # arm yaw joints^2
        "even_mass": RewardTerm(-1.0),  # std of normalised foot forces ^2 (100 if no foot down)
        "feet_under_hips": RewardTerm(-1.0, {"scale_m": 0.5}),  # per leg 1 - exp(-d_xy / 0.5)
        "orientation": RewardTerm(-1.0),  # code only: sum projected gravity xy ^2
    }


@dataclass
class Curriculum:
    """Sigma curriculum on an EMA of the tracking errors, stepped at resets (facts)."""

    pos_sigmas_m2: tuple[float, ...] = (2.0, 1.0, 0.5, 0.1, 0.05, 0.01, 0.005)  # divides e_pos^2
    pos_thresholds_m: tuple[float, ...] = (100.0, 1.0, 0.8, 0.5, 0.4, 0.2, 0.1)
    orn_sigmas_rad: tuple[float, ...] = (8.0, 4.0, 2.0, 1.0, 0.5)
    orn_thresholds_rad: tuple[float, ...] = (100.0, 1.0, 0.8, 0.6, 0.2)
    ema_rate: float = 0.01


@dataclass
class Randomisation:
    """facts/wbc-training.md "Domain randomisation and perturbations"; `enabled=False` for evaluation of nominal."""

    enabled: bool = True
    friction_range: tuple[float, float] = (0.1, 8.0)
    added_mass_kg: float = 0.25
    com_offset_m: float = 0.1
    mass_bodies: tuple[str, ...] = ("base", "link1", "link3", "link5", "link6")
    kp_ratio: tuple[float, float] = (0.5, 1.5)
    kd_ratio: tuple[float, float] = (0.5, 1.5)
    joint_damping: tuple[float, float] = (0.01, 0.5)
    joint_friction: tuple[float, float] = (0.0, 0.05)
    pushes: bool = True
    transports: bool = True
    push_every_s: float = 5.0
    push_linear_mps: float = 1.0
    push_angular_radps: float = 1.0
    transport_every_s: float = 4.0  # the code's 4 s (the paper says 20 s)
    transport_pos_std_m: tuple[float, float, float] = (0.1, 0.1, 0.01)
    transport_euler_std_rad: tuple[float, float, float] = (0.01, 0.01, 0.5)
    init_xy_m: float = 0.1
    init_yaw_rad: float = 0.05
    init_joint_range_frac: float = 0.05
    # Pose latency per episode, uniform in this range (s), instead of EnvConfig.pose_latency_s; None = fixed (the
    # facts' 10 ms). A controller trained on exactly 10 ms fell at +50 ms on the bus (docs/wbc_service.md).
    pose_latency_range_s: tuple[float, float] | None = None
    # Control latency per episode, uniform in this range (s), instead of EnvConfig.control_latency_s; None = fixed
    # (the facts' 20 ms). The controller trained on exactly 20 ms tracks worse with less or more on the bus
    # (docs/wbc_service.md, its control-latency sweep).
    control_latency_range_s: tuple[float, float] | None = None


def latency_range_from_ms(text: str | None, option: str = "--pose-latency-ms") -> tuple[float, float] | None:
    """"LO,HI" in ms (the `--pose-latency-ms` / `--control-latency-ms` of `umi wbc train` and
    tools/device/wbc_job.py) -> (low, high) in s for Randomisation's latency ranges, None for None (the option not
    given: the facts' fixed latency); ValueError with one sentence saying what to give."""
    if text is None:
        return None
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        lo = hi = -1.0
    if not 0.0 <= lo <= hi <= 500.0:
        raise ValueError(f"{option} {text!r}: give LO,HI in ms with 0 <= LO <= HI <= 500, e.g. 0,60")
    return lo / 1000.0, hi / 1000.0


def curriculum_levels_from_text(text: str, option: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """"SIGMA:BELOW,..." (the `--pos-curriculum` / `--orn-curriculum` of `umi wbc train` and
    tools/device/wbc_job.py: each level's sigma, entered when the error EMA is below BELOW) -> (sigmas,
    thresholds) for Curriculum; ValueError with one sentence saying what to give."""
    try:
        pairs = [tuple(float(v) for v in level.split(":")) for level in text.split(",")]
        ok = all(len(pair) == 2 and pair[0] > 0.0 and pair[1] > 0.0 for pair in pairs)
    except ValueError:
        ok = False
    if not ok:
        raise ValueError(f"{option} {text!r}: give SIGMA:BELOW levels separated by commas, both positive, e.g. "
                         "2:100,1:1,0.5:0.8 (the first is where training starts)")
    return tuple(p[0] for p in pairs), tuple(p[1] for p in pairs)


def curriculum_from_text(pos: str | None, orn: str | None) -> Curriculum | None:
    """The facts' curriculum with the levels of either axis replaced (None: neither given)."""
    if pos is None and orn is None:
        return None
    cur = Curriculum()
    if pos is not None:
        cur.pos_sigmas_m2, cur.pos_thresholds_m = curriculum_levels_from_text(pos, "--pos-curriculum")
    if orn is not None:
        cur.orn_sigmas_rad, cur.orn_thresholds_rad = curriculum_levels_from_text(orn, "--orn-curriculum")
    return cur


# Parameters whose values outside a range make no sense (a share, sigmas that divide).
_PARAM_RANGES = {("pose_reaching", "coarse_frac"): (0.0, 1.0),
                 ("pose_reaching", "coarse_sigma_pos_m2"): (1e-6, math.inf),
                 ("pose_reaching", "coarse_sigma_orn_rad"): (1e-6, math.inf)}


def rewards_with(overrides: list[str] | tuple[str, ...], table: dict[str, RewardTerm] | None = None
                 ) -> dict[str, RewardTerm]:
    """The reward table (the facts', or a recorded one) with `--reward` overrides: NAME=WEIGHT sets a term's
    weight, NAME.PARAM=VALUE one of its numeric parameters (e.g. pose_reaching.coarse_frac=0.5, whose
    pose_reaching.coarse_sigma_pos_m2 and .coarse_sigma_orn_rad default to 0.05 and 1.0: terms.pose_reaching);
    ValueError with one sentence saying what to give."""
    import inspect

    from umi_wbc.train import terms

    table = {name: RewardTerm(t.weight, dict(t.params)) for name, t in (table or reward_table()).items()}
    for text in overrides:
        key, sep, value_text = text.partition("=")
        name, _, param = key.strip().partition(".")
        try:
            value = float(value_text) if sep else None
        except ValueError:
            value = None
        if value is None or not math.isfinite(value):
            raise ValueError(f"--reward {text!r}: give NAME=WEIGHT or NAME.PARAM=VALUE with a finite number, "
                             "e.g. root_height=-0.5")
        if name not in table:
            raise ValueError(f"--reward {text!r}: no reward term {name!r}; the terms are {', '.join(table)}")
        if not param:
            table[name].weight = value
            continue
        # The table's numeric parameters and the term function's keyword ones with a numeric default.
        numeric = [p for p, v in table[name].params.items() if isinstance(v, int | float)]
        numeric += [p for p, arg in inspect.signature(getattr(terms, name)).parameters.items()
                    if isinstance(arg.default, int | float) and p not in numeric]
        if param not in numeric:
            raise ValueError(f"--reward {text!r}: {name} has no numeric parameter {param!r}; it has "
                             f"{', '.join(numeric) or 'none'}")
        lo, hi = _PARAM_RANGES.get((name, param), (-math.inf, math.inf))
        if not lo <= value <= hi:
            raise ValueError(f"--reward {text!r}: {name}.{param} must lie in [{lo}, {hi}]")
        table[name].params[param] = value
    return table


def _paper_target_times_s() -> tuple[float, ...]:
    # Imported when a config is made, not with this module: the observation builder imports torch, and every `umi`
    # command (the CLI names the PPO defaults below in its help) would pay for it (~1.6 s of CPU on 2 cores).
    from umi_wbc.obs import PAPER_TARGET_TIMES_S

    return PAPER_TARGET_TIMES_S


@dataclass
class EnvConfig:
    num_envs: int = 4096
    decimation: int = 4  # physics dt 5 ms x 4 = 50 Hz policy
    episode_s: float = 7.0  # training (evaluation: 17 s)
    control_latency_s: float = 0.020
    pose_latency_s: float = 0.010
    target_times_s: tuple[float, ...] = field(default_factory=_paper_target_times_s)
    target_frame: Literal["task", "body"] = "task"
    base_start_m: tuple[float, float, float] = (-0.5, 0.0, 0.3)  # from the trajectory origin (facts)
    termination_force_n: float = 1.0
    # Which contacts end a training episode. "facts": the official list (trunk, hips, thighs, arm links 1-5).
    # "survival": every contact the evaluation counts as a failure (all but the feet and the gripper: the calves
    # too). With "facts", 1500 iterations on an H100 learned to put its calves down: survival fell from 96 %
    # (150 it) to 74 %, every failure a calf contact (docs/wbc.md).
    terminate_on: Literal["facts", "survival"] = "survival"
    rewards: dict[str, RewardTerm] = field(default_factory=reward_table)
    curriculum: Curriculum = field(default_factory=Curriculum)
    randomisation: Randomisation = field(default_factory=Randomisation)
    seed: int = 0


def env_config(variant: Variant = "ours", **overrides) -> EnvConfig:
    """The config of one of the paper's variants (Table 1)."""
    cfg = EnvConfig(**overrides)
    if variant in ("no_preview", "deepwbc"):
        cfg.target_times_s = (0.0,)
    if variant in ("body_frame", "deepwbc"):
        cfg.target_frame = "body"
    return cfg


def eval_config(num_envs: int, target_times_s: tuple[float, ...], target_frame: Literal["task", "body"],
                episode_s: float = 17.0, seed: int = 1) -> EnvConfig:
    """The paper's evaluation protocol: 17 s, full randomisation but no pushes or transports, init noise +-5 cm
    xy, +-0.1 rad yaw, joints within 5 % of their range, 10 ms pose latency."""
    cfg = EnvConfig(num_envs=num_envs, episode_s=episode_s, target_times_s=tuple(target_times_s),
                    target_frame=target_frame, seed=seed)
    r = cfg.randomisation
    r.pushes, r.transports = False, False
    r.init_xy_m, r.init_yaw_rad, r.init_joint_range_frac = 0.05, 0.1, 0.05
    return cfg


# The facts' PPO exploration knobs; the CLI and the GPU job name these in their help, not copies of the numbers.
FACTS_ENTROPY_COEF = 0.01
FACTS_INIT_STD = 1.0


def ppo_config(num_steps_per_env: int = 24, max_iterations: int = 1500, fast: bool = True,
               entropy_coef: float = FACTS_ENTROPY_COEF, init_std: float = FACTS_INIT_STD) -> dict:
    """rsl-rl-lib 5.5.1 OnPolicyRunner config. fast=True: mjlab/legged_gym's 5 epochs x 4 minibatches and
    512-256-128 MLPs; fast=False: the official 32 epochs and 128-64-32 (facts). entropy_coef and init_std
    (the action noise's starting standard deviation) are the facts' values by default; lower ones are the knob
    for short budgets (docs/wbc.md)."""
    hidden = [512, 256, 128] if fast else [128, 64, 32]
    return {
        "num_steps_per_env": num_steps_per_env,
        "max_iterations": max_iterations,
        "save_interval": 50,
        "obs_groups": {"actor": ["actor"], "critic": ["critic"]},
        "multi_gpu": None,
        "algorithm": {
            "class_name": "PPO",
            "num_learning_epochs": 5 if fast else 32,
            "num_mini_batches": 4,
            "learning_rate": 1e-3,
            "schedule": "adaptive",
            "desired_kl": 0.01,
            "gamma": 0.99,
            "lam": 0.95,
            "entropy_coef": entropy_coef,
            "clip_param": 0.2,
            "max_grad_norm": 1.0,
            "value_loss_coef": 1.0,
            "use_clipped_value_loss": True,
        },
        "actor": {"class_name": "MLPModel", "hidden_dims": hidden, "activation": "elu",
                  "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": init_std}},
        "critic": {"class_name": "MLPModel", "hidden_dims": hidden, "activation": "elu"},
    }
