"""WBC training on the CPU: the environment's timing, a 2-iteration PPO smoke run, export and reload."""

from __future__ import annotations

import gzip
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from umi_robots import load_spec
from umi_traj.generators import generate
from umi_wbc.controller import load_controller
from umi_wbc.obs import LayoutMismatch
from umi_wbc.train.config import Curriculum, curriculum_from_text, env_config, rewards_with
from umi_wbc.train.env import WbcEnv

SPEC = load_spec()


@pytest.fixture(scope="module")
def toss_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("traj") / "toss.npz"
    generate("toss", count=3, seed=0).save(path)
    return path


@pytest.fixture(scope="module")
def env(toss_file):
    from umi_traj.trajset import TrajectorySet

    cfg = env_config(num_envs=2, seed=0)
    return WbcEnv(cfg, TrajectorySet.load(toss_file).pack_torch("cpu"), device="cpu")


def test_a_reset_can_choose_each_envs_trajectory(env):
    """umi wbc eval covers its set in order (episode i on trajectory i): reset_all takes each env's trajectory,
    and the targets the envs see are that trajectory's."""
    ahead_s = torch.tensor([0.0, 1.0, 2.0, 3.0])
    env.reset_all(torch.tensor([1, 1]))
    assert env.traj_id.tolist() == [1, 1]
    same = env.target_pos_at_m(ahead_s)
    torch.testing.assert_close(same[0], same[1])  # one trajectory, task frames at their reset (identity)
    env.reset_all(torch.tensor([2, 1]))
    assert env.traj_id.tolist() == [2, 1]
    other = env.target_pos_at_m(ahead_s)
    torch.testing.assert_close(other[1], same[1])
    assert (other[0] - same[0]).norm(dim=-1).max() > 0.01  # another toss
    env.reset_all()
    assert env.traj_id.min() >= 0 and env.traj_id.max() < 3  # random draws again


def test_env_observations_and_timing(env):
    obs = env.get_observations()
    assert obs["actor"].shape == (2, 132) and torch.isfinite(obs["critic"]).all()
    # 20 ms control latency at 5 ms physics and 4 substeps: every substep applies the previous policy action.
    assert env._lag_index.shape == (4, 2) and (env._lag_index == 1).all()
    # Preview targets land at their times: the env's lookup equals the trajectory's at t + each preview time.
    t = env._episode_time_s().unsqueeze(-1) + env.target_times
    targets = env._targets_in_task(t)
    pos, _, _ = env.traj.lookup(env.traj_id, t)
    assert targets[..., :3, 3] == pytest.approx(pos, abs=1e-6)  # no transport yet: task frame = trajectory frame
    # The env itself looks its targets up by grid index (20 ms policy steps, 5 ms preview steps, 200 Hz grid).
    assert env._grid_step == 4 and env._preview_offsets[1].tolist() == [-12, -8, -4, 0, 4, 8, 12, 200]
    assert env._targets_ahead(env._preview_offsets) == pytest.approx(targets, abs=1e-6)
    for _ in range(3):
        obs, reward, dones, extras = env.step(torch.zeros(2, 18))
    assert torch.isfinite(obs["actor"]).all() and (reward >= 0).all()
    assert "time_outs" in extras and {"/reward/pose_reaching", "/track/pos_err_m"} <= set(extras["log"])


def test_pose_latency_reads_the_tcp_two_physics_steps_back(env):
    env.step(torch.full((2, 18), 0.5))  # move, so that the TCP pose differs from substep to substep
    now = env.site_xpos[:, env.tcp_site]
    assert env.tcp_pos_hist[-1] == pytest.approx(now)  # the record's newest slot is the current pose
    assert (env.pose_lag == 2).all()  # 10 ms at 5 ms physics
    # What the observation uses: two physics steps older than now.
    assert (env.tcp_pos_hist[-3] - now).norm(dim=-1).max() > 0


def test_randomised_pose_latency_per_episode_reads_each_envs_own_slot(toss_file):
    from umi_traj.trajset import TrajectorySet

    cfg = env_config(num_envs=6, seed=0)
    cfg.randomisation.pose_latency_range_s = (0.0, 0.06)
    env = WbcEnv(cfg, TrajectorySet.load(toss_file).pack_torch("cpu"), device="cpu")
    # 60 ms = 12 physics steps: three policy steps of record behind the newest one.
    assert env.tcp_pos_hist.shape[0] == 16
    assert ((env.pose_lag >= 0) & (env.pose_lag <= 12)).all() and len(set(env.pose_lag.tolist())) > 1
    for _ in range(4):  # fill the record with motion
        env.step(torch.full((6, 18), 0.5))
    critic = env._compute_obs()["critic"]  # noise-free: the clean actor terms, then the privileged ones
    # The same observation with each env's delayed pose moved into the newest slot and no lag.
    lag = env.pose_lag.clone()
    rows = torch.arange(6)
    env.tcp_pos_hist[-1] = env.tcp_pos_hist[15 - lag, rows].clone()
    env.tcp_rot_hist[-1] = env.tcp_rot_hist[15 - lag, rows].clone()
    env.pose_lag.zero_()
    assert env._compute_obs()["critic"] == pytest.approx(critic, abs=1e-6)
    with pytest.raises(ValueError, match="pose_latency_range_s"):
        bad = env_config(num_envs=1)
        bad.randomisation.pose_latency_range_s = (0.05, 0.01)
        WbcEnv(bad, TrajectorySet.load(toss_file).pack_torch("cpu"), device="cpu")


def test_control_latency_fixed_or_drawn_per_episode_delays_each_envs_action_by_its_own_latency(toss_file):
    from umi_traj.trajset import TrajectorySet

    packed = TrajectorySet.load(toss_file).pack_torch("cpu")
    fixed = WbcEnv(env_config(num_envs=1, control_latency_s=0.010), packed, device="cpu")
    assert fixed._lag_index[:, 0].tolist() == [1, 1, 0, 0]  # 10 ms: the new action acts from the third substep on
    cfg = env_config(num_envs=8, seed=0)
    cfg.randomisation.control_latency_range_s = (0.0, 0.03)
    env = WbcEnv(cfg, packed, device="cpu")
    lag = env.control_lag  # physics steps of 5 ms, drawn per env
    assert ((lag >= 0) & (lag <= 6)).all() and len(set(lag.tolist())) > 2 and env.action_hist.shape[0] == 3
    # Substep s of a policy step applies the action issued ceil((L - s) / 4) policy steps before (0 once L <= s).
    for e, latency in enumerate(lag.tolist()):
        assert env._lag_index[:, e].tolist() == [max(0, math.ceil((latency - s) / 4)) for s in range(4)], latency
    for value in (0.1, 0.3):  # two policy steps: each substep's PD target is the action its env's latency reaches
        env.step(torch.full((8, 18), value))
    issued = {0: 0.3, 1: 0.1, 2: 0.0}  # policy steps back -> that action (none before the first)
    expected = torch.stack([env.default_q + 0.25 * issued[k] for k in env._lag_index.flatten().tolist()])
    assert env.sub_targets.reshape(-1, 18) == pytest.approx(expected.reshape(-1, 18), abs=1e-6)
    with pytest.raises(ValueError, match="control_latency_range_s"):
        bad = env_config(num_envs=1)
        bad.randomisation.control_latency_range_s = (0.03, 0.01)
        WbcEnv(bad, packed, device="cpu")


def test_two_iterations_train_export_and_reload(toss_file, tmp_path):
    from umi_wbc.train.train import train

    result = train(toss_file, tmp_path / "run", iterations=2, num_envs=2, device="cpu", num_steps_per_env=4)
    assert result["iterations"] == 2
    out = tmp_path / "run"
    # The checkpoint carries the curriculum; resuming continues the iteration count and the curriculum.
    # weights_only=False: rsl-rl's checkpoint holds plain Python "infos"; this file is the one the test just wrote.
    saved = torch.load(out / "model_1.pt", weights_only=False)["infos"]["curriculum"]
    assert saved["sigma_level"] == result["sigma_level"]
    assert len((out / "metrics.jsonl").read_text().splitlines()) == 2
    resumed = train(toss_file, tmp_path / "resumed", iterations=1, num_envs=2, device="cpu", num_steps_per_env=4,
                    resume=out / "model_1.pt")
    assert resumed["iterations"] == 3 and resumed["sigma_level"] >= saved["sigma_level"]
    # A chunk resumed in the same run from an earlier checkpoint (as after a chunk killed past it) writes the
    # iterations after it again, and the file keeps each iteration once.
    first_rows = (out / "metrics.jsonl").read_text().splitlines()
    train(toss_file, out, iterations=1, num_envs=2, device="cpu", num_steps_per_env=4, resume=out / "model_0.pt")
    rows = (out / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(r)["it"] for r in rows] == [0, 1] and rows[0] == first_rows[0] and rows[1] != first_rows[1]
    # The controller of a run trained in chunks records the training time of all of them.
    assert resumed["total_wall_s"] == pytest.approx(result["wall_s"] + resumed["wall_s"])
    meta = json.loads((tmp_path / "resumed" / "controller.json").read_text())
    assert meta["train_wall_s"] == pytest.approx(resumed["total_wall_s"])
    controller = load_controller(out, SPEC)
    assert controller.layout.dim == 132
    action = controller.act(torch.zeros(1, 132))
    assert action.shape == (1, 18) and torch.isfinite(action).all()
    meta = json.loads((out / "controller.json").read_text())
    assert meta["joint_names"] == list(SPEC.joint_names) and meta["action_scale"] == 0.25
    assert np.isclose(meta["policy_dt_s"], 0.02)
    # A controller trained for other preview times is refused with the difference named.
    meta["observation"]["target_times_s"] = [0.02, 0.04, 0.06, 1.0]
    meta["observation"]["terms"] = None
    (out / "controller.json").write_text(json.dumps(meta))
    from umi_wbc.obs import ObsLayout

    with pytest.raises(LayoutMismatch, match="target_times_s"):
        load_controller(out, SPEC, expected=ObsLayout(SPEC.joint_names, SPEC.default_joint_pos_rad))


def test_the_ppo_knobs_reach_the_runner_and_the_run_config(toss_file, tmp_path):
    from umi_wbc.train.train import train

    train(toss_file, tmp_path / "run", iterations=1, num_envs=2, device="cpu", num_steps_per_env=4,
          entropy_coef=0.0, init_std=0.3, curriculum=curriculum_from_text("2:100,0.5:1,0.002:0.09", "8:100"),
          reward_overrides=("root_height=-0.5", "pose_reaching.coarse_frac=0.5"),
          control_latency_range_s=(0.01, 0.03), episode_s=3.0)
    ppo = json.loads((tmp_path / "run" / "config.json").read_text())["ppo"]
    assert ppo["algorithm"]["entropy_coef"] == 0.0
    assert ppo["actor"]["distribution_cfg"]["init_std"] == 0.3
    row = json.loads((tmp_path / "run" / "metrics.jsonl").read_text().splitlines()[-1])
    assert abs(row["action_std"] - 0.3) < 0.05, row["action_std"]  # the default starts at 1.0
    # A chunk resumed without the knobs keeps them (config.json is rewritten with what ran); a --reward given
    # again applies on top of the recorded table.
    train(toss_file, tmp_path / "run", iterations=1, num_envs=2, device="cpu", num_steps_per_env=4,
          resume=tmp_path / "run" / "model_0.pt", reward_overrides=("pose_reaching.coarse_sigma_pos_m2=0.1",))
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["ppo"]["algorithm"]["entropy_coef"] == 0.0
    assert config["ppo"]["actor"]["distribution_cfg"]["init_std"] == 0.3
    assert config["env"]["randomisation"]["control_latency_range_s"] == [0.01, 0.03]
    assert config["env"]["episode_s"] == 3.0  # the training episode's length (EnvConfig's: 7 s)
    cur = config["env"]["curriculum"]
    assert cur["pos_sigmas_m2"] == [2.0, 0.5, 0.002] and cur["pos_thresholds_m"] == [100.0, 1.0, 0.09]
    assert cur["orn_sigmas_rad"] == [8.0] and cur["orn_thresholds_rad"] == [100.0]
    rewards = config["env"]["rewards"]
    assert rewards["root_height"] == {"weight": -0.5, "params": {"target_m": 0.35}}
    assert rewards["pose_reaching"]["params"] == {"coarse_frac": 0.5, "coarse_sigma_pos_m2": 0.1}
    assert rewards["body_ee_alignment"]["params"]["joints"] == ["joint1", "joint5"]
    # Its controller records them, and a warm start from it keeps them (a knob given again wins), its action
    # noise starting at the std the run ended at.
    training = json.loads((tmp_path / "run" / "controller.json").read_text())["training"]
    assert training["env"] == config["env"] and training["ppo"] == config["ppo"]
    train(toss_file, tmp_path / "warm", iterations=1, num_envs=2, device="cpu", num_steps_per_env=4,
          init_from=tmp_path / "run", reward_overrides=("root_height=-0.25",))
    warm = json.loads((tmp_path / "warm" / "config.json").read_text())
    assert warm["env"]["curriculum"] == cur and warm["env"]["episode_s"] == 3.0
    assert warm["env"]["randomisation"]["control_latency_range_s"] == [0.01, 0.03]
    assert warm["env"]["rewards"]["root_height"]["weight"] == -0.25
    assert warm["env"]["rewards"]["pose_reaching"]["params"] == rewards["pose_reaching"]["params"]
    assert warm["ppo"]["algorithm"]["entropy_coef"] == 0.0
    assert warm["ppo"]["actor"]["distribution_cfg"]["init_std"] == pytest.approx(training["action_std"])
    run_wall_s = json.loads((tmp_path / "run" / "controller.json").read_text())["train_wall_s"]
    assert warm["warm_start"] == {"init_from": str(tmp_path / "run"), "iterations": 2, "env_steps": 2 * 4 * 2,
                                  "train_wall_s": pytest.approx(run_wall_s)}
    # An export of the warm-started run's checkpoint counts on from the controller, with the run's own knobs.
    from umi_wbc.train.train import export_checkpoint

    export_checkpoint(tmp_path / "warm", tmp_path / "warm" / "model_2.pt", tmp_path / "warm_ctrl")
    meta = json.loads((tmp_path / "warm_ctrl" / "controller.json").read_text())
    assert meta["iterations"] == 3 and meta["env_steps"] == 3 * 4 * 2 and meta["init_from"] == str(tmp_path / "run")
    assert run_wall_s < meta["train_wall_s"] < run_wall_s + 60.0
    assert meta["training"]["env"] == warm["env"]


def test_reward_overrides_set_weights_and_numeric_parameters_and_bad_ones_are_refused():
    table = rewards_with(["root_height=-0.5", "joint_limit.soft_ratio=0.8", "pose_reaching.coarse_frac=0.3"])
    assert table["root_height"].weight == -0.5 and table["joint_limit"].params == {"soft_ratio": 0.8}
    assert table["pose_reaching"].params == {"coarse_frac": 0.3}
    assert rewards_with([])["root_height"].weight == -1.0  # the facts' table, a fresh copy
    for bad, says in (("foo=1", "no reward term 'foo'"), ("root_height", "NAME=WEIGHT"), ("root_height=x", "finite"),
                      ("root_height=nan", "finite"), ("joint_limit.lo=1", "no numeric parameter 'lo'"),
                      ("body_ee_alignment.joints=1", "it has none"),
                      ("pose_reaching.coarse_frac=1.5", r"must lie in \[0.0, 1.0\]"),
                      ("pose_reaching.coarse_sigma_pos_m2=0", "must lie in")):
        with pytest.raises(ValueError, match=says):
            rewards_with([bad])


def test_curriculum_levels_come_from_text_and_a_shorter_one_keeps_a_resumed_level_in_range(env):
    cur = curriculum_from_text(None, "4:100,1:0.5")
    assert cur.orn_sigmas_rad == (4.0, 1.0) and cur.orn_thresholds_rad == (100.0, 0.5)
    assert cur.pos_sigmas_m2 == Curriculum().pos_sigmas_m2  # the axis not given keeps the facts' levels
    assert curriculum_from_text(None, None) is None
    for bad in ("2:100,1", "2:100,x:1", "0:100", "2:-1", ""):
        with pytest.raises(ValueError, match="--pos-curriculum .*SIGMA:BELOW"):
            curriculum_from_text(bad, None)
    # A checkpoint at level 6 of the facts' 7 position levels, resumed with 7 (the env's): it stays at 6; past
    # the end of the orientation's 5 levels: their last.
    env.set_curriculum_state({"sigma_level": [6, 9], "err_ema": [0.08, 0.16]})
    assert env.sigma_level == [6, 4]


def test_eval_of_an_exported_controller_prints_the_issue_keys(toss_file, tmp_path):
    from helpers import umi_cli

    from umi_wbc.train.train import train

    train(toss_file, tmp_path / "run", iterations=1, num_envs=2, device="cpu", num_steps_per_env=4)
    out = umi_cli("wbc", "eval", "-c", str(tmp_path / "run"), "-t", str(toss_file), "--episodes", "2",
                  "--seconds", "0.3", "--json", timeout_s=300)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert {"pos_err_cm", "orn_err_deg", "survival_pct", "power_w", "episodes"} <= set(r)
    assert r["episodes"] == 2 and 0 <= r["survival_pct"] <= 100 and r["power_w"] > 0 and r["seed"] == 1
    # --nominal: the same episodes on the nominal robot from the nominal start (no draws): other errors.
    nominal = umi_cli("wbc", "eval", "-c", str(tmp_path / "run"), "-t", str(toss_file), "--episodes", "2",
                      "--seconds", "0.3", "--nominal", "--json", timeout_s=300)
    assert nominal.returncode == 0, nominal.stderr
    n = json.loads(nominal.stdout.strip().splitlines()[-1])
    assert r["randomised"] is True and n["randomised"] is False and n["pos_err_cm"] != r["pos_err_cm"]
    # --action-noise-std: the same nominal episodes with training's action noise: other errors, the std recorded.
    noisy = umi_cli("wbc", "eval", "-c", str(tmp_path / "run"), "-t", str(toss_file), "--episodes", "2",
                    "--seconds", "0.3", "--nominal", "--action-noise-std", "0.5", "--json", timeout_s=300)
    assert noisy.returncode == 0, noisy.stderr
    z = json.loads(noisy.stdout.strip().splitlines()[-1])
    assert z["action_noise_std"] == 0.5 and n["action_noise_std"] == 0.0 and z["pos_err_cm"] != n["pos_err_cm"]
    # Settled steps: every previewed target within 2 mm of the current one. A still target: all steps, and
    # their error is the whole error; a target moving at 0.3 m/s: none.
    from umi_traj.trajset import TrajectorySet, default_meta
    from umi_wbc.train.eval import evaluate

    t = np.arange(0.0, 3.0, 0.005)
    q = np.tile([0.0, 1.0, 0.0, 0.0], (len(t), 1))
    for speed_mps, settled_pct in ((0.0, 100.0), (0.3, 0.0)):
        path = tmp_path / f"line_{speed_mps}.npz"
        pos = np.stack([speed_mps * t, 0 * t, 0 * t], axis=-1)
        TrajectorySet.from_trajectories([(t, pos, q, 0 * t)], default_meta("test", "test", 200.0)).save(path)
        e = evaluate(tmp_path / "run", path, episodes=2, episode_s=0.3, randomise=False)
        assert e["settled"]["steps_pct"] == pytest.approx(settled_pct), speed_mps
        if settled_pct:
            assert e["settled"]["pos_err_cm"] == pytest.approx(e["pos_err_cm"], rel=1e-5)
            assert e["settled"]["pos_bias_cm"] == pytest.approx(e["pos_bias_cm"], abs=2e-3)
        else:
            assert e["settled"]["pos_err_cm"] is None
    # Segments between named events: steps at (k + 1) * 20 ms, events at 0.11 and 0.21 s of a 0.3 s episode, so
    # five steps in each part; none for a set without events or with other events per trajectory.
    assert e["pos_err_cm_by_segment"] is None and e["orn_err_deg_by_segment"] is None
    meta = default_meta("test", "test", 200.0)
    meta["trajectories"] = [{"events_s": {"b_s": 0.21, "a_s": 0.11}}]
    TrajectorySet.from_trajectories([(t, pos, q, 0 * t)], meta).save(tmp_path / "events.npz")
    e = evaluate(tmp_path / "run", tmp_path / "events.npz", episodes=2, episode_s=0.3, randomise=False)
    seg = e["pos_err_cm_by_segment"]
    assert list(seg) == ["start-a", "a-b", "b-end"]
    assert [v["steps_pct"] for v in seg.values()] == pytest.approx([100 / 3] * 3)
    assert sum(v["err_share_pct"] for v in seg.values()) == pytest.approx(100.0)
    assert sum(v["steps_pct"] * v["pos_err_cm"] for v in seg.values()) / 100 == pytest.approx(e["pos_err_cm"])
    orn = e["orn_err_deg_by_segment"]
    assert list(orn) == list(seg) and sum(v["err_share_pct"] for v in orn.values()) == pytest.approx(100.0)
    assert list(e["falls_by_segment"]) == list(seg)  # every episode that did not survive, once, where it stopped
    assert sum(e["falls_by_segment"].values()) == round(e["episodes"] * (1.0 - e["survival_pct"] / 100.0))
    assert len(e["fallen_episodes"]) == sum(e["falls_by_segment"].values())
    assert sum(v["steps_pct"] * orn[k]["orn_err_deg"] for k, v in seg.items()) / 100 == pytest.approx(e["orn_err_deg"])
    # A controller of one iteration under heavy action noise falls within a second of a toss: each fall is
    # listed once, with its trajectory and time, and counted in the part of that trajectory it fell in.
    noisy = evaluate(tmp_path / "run", toss_file, episodes=4, episode_s=3.0, action_noise_std=2.0)
    fallen = noisy["fallen_episodes"]
    assert noisy["survival_pct"] == 0.0 and [f["episode"] for f in fallen] == [0, 1, 2, 3]
    # Each with the body whose contact ended it: one that survival does not allow (a fall, not a NaN reset).
    allowed = load_spec().survival_allowed_bodies
    assert all(isinstance(f["contact"], str) and f["contact"] not in allowed for f in fallen), fallen
    tosses = TrajectorySet.load(toss_file)
    where = {}
    for f in fallen:
        assert 0.0 < f["at_s"] < 3.0 and 0 <= f["trajectory"] < len(tosses)
        events = sorted(tosses.info(f["trajectory"])["events_s"].items(), key=lambda kv: kv[1])
        passed = [name.removesuffix("_s") for name, t_s in events if t_s <= f["at_s"] + 1e-9]
        upcoming = events[len(passed)][0].removesuffix("_s") if len(passed) < len(events) else "end"
        label = f"{passed[-1] if passed else 'start'}-{upcoming}"
        where[label] = where.get(label, 0) + 1
    assert {k: v for k, v in noisy["falls_by_segment"].items() if v} == where
    meta["trajectories"] = [{"events_s": {"a_s": 0.11}}, {"events_s": {"c_s": 0.11}}]
    mixed = TrajectorySet.from_trajectories([(t, pos, q, 0 * t)] * 2, meta)
    from umi_wbc.train.eval import _segments

    assert _segments(mixed, "cpu") is None
    bad = umi_cli("wbc", "eval", "-c", str(tmp_path / "nothing"), "-t", str(toss_file), "--json")
    assert bad.returncode != 0 and "controller.json" in bad.stderr


def test_an_env_step_never_waits_for_the_device(toss_file):
    """Reading a device value on the host (a 0-d tensor as an index, int(), .item()) or making a tensor from host
    data (torch.tensor, as_tensor) in a step would make the CPU wait for the GPU, which then idles while the CPU
    queues the rest of the step. Pushes, transports and resets run as masks in every step: all paths are seen."""
    from umi_traj.trajset import TrajectorySet
    from umi_wbc.train.bench import count_ops

    env = WbcEnv(env_config(num_envs=3, seed=2), TrajectorySet.load(toss_file).pack_torch("cpu"), device="cpu")
    gen = torch.Generator().manual_seed(0)
    counted = count_ops(env, [torch.randn(3, 18, generator=gen) for _ in range(3)])
    assert counted["device_waits"] == []
    assert counted["ops_per_step"] >= sum(counted[f"ops{name}"] for name in ("_apply_action", "_after_physics",
                                                                              "_after_step1")) > 0
    env.step(torch.zeros(3, 18))  # the counting wrappers are gone again: the env steps as before


def test_a_rollout_step_never_waits_for_the_device(toss_file, tmp_path):
    """rsl-rl's collection loop (act, env.step, the algorithm's and the logger's processing of the step) queues
    its work without reading device values: rsl-rl's own logger read the finished episodes to the host in every
    step (checked here too, so the counter would see a wait if one came back)."""
    from umi_wbc.train.bench import OpCounter
    from umi_wbc.train.config import ppo_config
    from umi_wbc.train.train import _IterationLog, _runner_class, make_env

    env = make_env(toss_file, "ours", 4, "cpu", seed=3)
    runner = _runner_class()(env, ppo_config(num_steps_per_env=30, max_iterations=1), log_dir=str(tmp_path),
                             device="cpu")
    log = _IterationLog(runner, None, 1)
    runner.logger.init_logging_writer()  # what learn() does first: a writer, so the logger keeps episodes
    obs = env.get_observations()
    gen = torch.Generator().manual_seed(0)
    with torch.inference_mode(), OpCounter() as counted:
        for _ in range(30):  # random actions: episodes end within a few steps
            actions = runner.alg.act(obs) + torch.randn(4, 18, generator=gen) * 3.0
            obs, rewards, dones, extras = env.step(actions)
            runner.alg.process_env_step(obs, rewards, dones, extras)
            runner.logger.process_env_step(rewards, dones, extras)
    assert counted.waits == []
    log.episodes.flush()
    assert len(runner.logger.rewbuffer) == len(runner.logger.lenbuffer) > 0
    with OpCounter() as counted:
        log.episodes._process(rewards, torch.ones_like(dones), extras)  # rsl-rl's own
    assert counted.waits, "rsl-rl's logger no longer waits: _EpisodeStats may go"


def test_the_device_episode_stats_keep_what_rsl_rls_logger_keeps():
    from rsl_rl.utils.logger import Logger

    from umi_wbc.train.train import _EpisodeStats

    def logger():
        lg = Logger(None, {"algorithm": {}}, {}, num_envs=6, is_distributed=False, gpu_world_size=1,
                    gpu_global_rank=0, device="cpu")
        lg.writer = object()  # a writer is what makes it keep episodes
        return lg

    theirs, ours = logger(), logger()
    stats = _EpisodeStats(ours, "cpu")
    gen = torch.Generator().manual_seed(4)
    for _ in range(120):
        rewards, dones = torch.rand(6, generator=gen), torch.rand(6, generator=gen) < 0.3
        theirs.process_env_step(rewards, dones, {"log": {"x": rewards.mean()}})
        ours.process_env_step(rewards, dones, {"log": {"x": rewards.mean()}})
    stats.flush()
    assert len(ours.rewbuffer) == 100 and len(ours.ep_extras) == len(theirs.ep_extras) == 120
    # The last 100 episodes: the same set (the deque keeps them in env order within a step, the ring by slot).
    assert sorted(ours.rewbuffer) == pytest.approx(sorted(theirs.rewbuffer))
    assert sorted(ours.lenbuffer) == sorted(theirs.lenbuffer)
    assert torch.equal(ours.cur_reward_sum, theirs.cur_reward_sum)


def test_the_op_counter_sees_each_kind_of_host_wait():
    from umi_wbc.train.bench import count_ops

    class Steps:  # the three torch phases of an env step, each with one kind of wait beside a plain op
        x, level, mask = torch.arange(6.0).reshape(2, 3), torch.tensor(1), torch.tensor([True, False, True])

        def _apply_action(self, a):
            return (self.x * a)[:, self.level]  # a 0-d tensor as an index: read on the host

        def _after_physics(self):
            return self.x + torch.tensor([1.0, 2.0, 3.0])  # a tensor from host data

        def _after_step1(self):
            return self.x[:, self.mask].sum()  # a boolean index

        def step(self, a):
            self._apply_action(a), self._after_physics(), self._after_step1()

    counted = count_ops(Steps(), [torch.tensor(2.0)])
    assert len(counted["device_waits"]) == 3, counted["device_waits"]
    assert counted["ops_apply_action"] >= 2 and counted["ops_after_physics"] >= 2 and counted["ops_after_step1"] >= 2


def test_transport_moves_the_task_frame_about_the_base(toss_file):
    from umi_traj.trajset import TrajectorySet

    cfg = env_config(num_envs=4, seed=3)
    r = cfg.randomisation
    r.pushes = False
    r.transport_every_s = 0.02  # every policy step
    r.transport_pos_std_m = (0.0, 0.0, 0.0)
    r.transport_euler_std_rad = (0.0, 0.0, 0.5)  # yaw only: a rotation about the base's vertical axis
    env = WbcEnv(cfg, TrajectorySet.load(toss_file).pack_torch("cpu"), device="cpu")
    t = env._episode_time_s().unsqueeze(-1) + 0.5
    before = env._targets_in_task(t)[:, 0, :3, 3]
    env._perturb()  # what step() does after the physics; episode_length_buf is 0: nothing yet
    assert env._targets_in_task(t)[:, 0, :3, 3] == pytest.approx(before)
    env.episode_length_buf += 1
    env._perturb()
    after = env._targets_in_task(t)[:, 0, :3, 3]
    base = env.qpos[:, 0:3]
    # Horizontal distance and height relative to the base are kept; the bearing changes (the task frame turned).
    assert (after - base)[:, :2].norm(dim=-1) == pytest.approx((before - base)[:, :2].norm(dim=-1), abs=1e-5)
    assert after[:, 2] == pytest.approx(before[:, 2], abs=1e-5)
    assert (after - before).norm(dim=-1).max() > 1e-3


def test_a_masked_reset_resets_those_envs_and_leaves_the_others(toss_file):
    """Resets take a mask (no GPU sync to select envs): the masked env starts over, the other keeps its state."""
    from umi_traj.trajset import TrajectorySet

    env = WbcEnv(env_config(num_envs=2, seed=5), TrajectorySet.load(toss_file).pack_torch("cpu"), device="cpu")
    for _ in range(3):
        env.step(torch.full((2, 18), 0.3))
    keep = {k: getattr(env, k)[1].clone() for k in ("qpos", "qvel", "task_offset", "kp", "body_mass")}
    steps_kept = int(env.episode_length_buf[1])
    env._reset(torch.tensor([True, False]))
    assert int(env.episode_length_buf[0]) == 0 and int(env.episode_length_buf[1]) == steps_kept == 3
    assert float(env.qvel[0].abs().max()) == 0.0 and float(env.action[0].abs().max()) == 0.0
    assert env.qpos[0, 2] == pytest.approx(env_config().base_start_m[2])
    for k, v in keep.items():
        assert torch.equal(getattr(env, k)[1], v), k
    # Randomised fields of the reset env are drawn around nominal: kp is nominal x a ratio from the table's range.
    lo, hi = env.cfg.randomisation.kp_ratio
    ratio = env.kp[0] / env.kp_nominal
    assert bool(((ratio >= lo - 1e-6) & (ratio <= hi + 1e-6)).all())


def test_every_randomised_field_is_drawn_from_its_own_range(toss_file):
    """The resets' draws come from one block of uniform numbers (_UniformDraws): each field from its range, each
    from its own columns (kp and kd ratios share a range, not their numbers)."""
    from umi_traj.trajset import TrajectorySet

    env = WbcEnv(env_config(num_envs=256, seed=6), TrajectorySet.load(toss_file).pack_torch("cpu"), device="cpu")
    dr, eps = env.cfg.randomisation, 1e-5

    def within(x, lo, hi, spread_frac=0.8):
        assert float(x.min()) >= lo - eps and float(x.max()) <= hi + eps, (float(x.min()), float(x.max()), lo, hi)
        assert float(x.max() - x.min()) >= spread_frac * (hi - lo)  # the whole range, not a corner of it

    within(env.geom_friction[:, env.dr_geoms, 0], *dr.friction_range)
    within(env.body_mass[:, env.dr_bodies] - env._nominal["body_mass"][:, env.dr_bodies],
           -dr.added_mass_kg, dr.added_mass_kg)
    within(env.body_ipos[:, env.dr_bodies] - env._nominal["body_ipos"][:, env.dr_bodies],
           -dr.com_offset_m, dr.com_offset_m)
    within(env.kp_ratio, *dr.kp_ratio)
    within(env.kd_ratio, *dr.kd_ratio)
    within(env.dof_damping[:, 6:], *dr.joint_damping)
    within(env.dof_frictionloss[:, 6:], *dr.joint_friction)
    within(env.qpos[:, 0] - env.cfg.base_start_m[0], -dr.init_xy_m, dr.init_xy_m)
    assert not torch.equal(env.kp_ratio, env.kd_ratio)
    assert not torch.equal(env.dof_damping[:, 6:], env.dof_frictionloss[:, 6:])


def test_training_ends_an_episode_on_every_contact_the_evaluation_counts(env, toss_file):
    """terminate_on="survival" (default): the calves end an episode too, the gripper does not; "facts": the
    official list only."""
    from umi_traj.trajset import TrajectorySet

    bodies = env.model.contact_bodies
    ends = {b for b, m in zip(bodies, env.termination_mask.tolist(), strict=True) if m}
    assert {"FL_calf", "RR_calf", "base", "link5"} <= ends and "link6" not in ends
    facts = WbcEnv(env_config(num_envs=1, terminate_on="facts"), TrajectorySet.load(toss_file).pack_torch("cpu"),
                   device="cpu")
    official = {b for b, m in zip(bodies, facts.termination_mask.tolist(), strict=True) if m}
    assert official == set(SPEC.termination_bodies)


def test_the_graphed_physics_equals_launching_each_kernel(toss_file):
    """The physics and step1 run as Warp graphs on the CPU too (replayed in C++): bitwise what launching each
    kernel from Python gives, over steps with pushes of random actions and a reset of one env."""
    import warp as wp

    from umi_traj.trajset import TrajectorySet
    from umi_wbc.train import env as env_module

    def run(graphs: bool) -> list[torch.Tensor]:
        env = WbcEnv(env_config(num_envs=2, seed=3), TrajectorySet.load(toss_file).pack_torch("cpu"), device="cpu")
        if not graphs:  # what the step did before the CPU had graphs
            env._physics = env._substeps
            env._step1 = lambda: env_module.mjw.step1(env.m, env.d)
        gen = torch.Generator().manual_seed(0)
        out = []
        for k in range(12):
            if k == 6:
                env._reset(torch.tensor([True, False]))
            obs, _, _, _ = env.step(torch.rand(2, 18, generator=gen) - 0.5)
            out.append(obs["actor"].clone())
        assert (env._physics_graph.graph is not None) == graphs and (env._step1_graph.graph is not None) == graphs
        return out

    with wp.ScopedDevice("cpu"):
        graphed, launched = run(True), run(False)
    assert all(torch.equal(a, b) for a, b in zip(graphed, launched, strict=True))


def test_the_step_updates_the_envs_state_in_place(toss_file):
    """Every state tensor keeps its storage across steps, resets and a curriculum restore (what a CUDA graph of
    the step needs: it reads the storage it was captured with); only the step's per-env results are new."""
    from umi_traj.trajset import TrajectorySet

    env = WbcEnv(env_config(num_envs=2, seed=1), TrajectorySet.load(toss_file).pack_torch("cpu"), device="cpu")
    env.step(torch.zeros(2, 18))

    def storage() -> dict[str, int]:
        return {k: v.data_ptr() for k, v in vars(env).items() if isinstance(v, torch.Tensor)}

    before = storage()
    # Kept alive, so that a tensor the step replaces cannot get the freed storage's address back (the allocator
    # reused it once for step_pos_err_m, and a new tensor looked like one updated in place).
    held = [v for v in vars(env).values() if isinstance(v, torch.Tensor)]
    for _ in range(4):
        env.step(torch.full((2, 18), 0.5))
    env._reset(torch.tensor([True, False]))
    env.set_curriculum_state(env.curriculum_state())
    env.episode_length_buf = torch.tensor([5, 7])  # what rsl-rl's runner does at the start of learn()
    assert env.episode_length_buf.tolist() == [5, 7]
    env.step(torch.zeros(2, 18))
    after = storage()
    del held
    moved = {k for k in before if before[k] != after.get(k)}
    assert moved == {"step_pos_err_m", "step_orn_err_rad", "step_contact_force_n", "step_target_pos_m"}, moved
    with pytest.raises(ValueError, match="step graphs are CUDA graphs"):
        env.capture_step_graphs()


def test_training_curves_take_the_resumed_chunks_rows_of_iterations_a_killed_chunk_also_wrote(tmp_path):
    from umi_wbc.train.curves import read_metrics

    # Iterations 0-3, killed after the checkpoint at 1; resumed from it: 2 and 3 again, then 4.
    rows = [{"it": it, "pos_err_m": err} for it, err in ((0, 0.5), (1, 0.4), (2, 0.9), (3, 0.9), (2, 0.3),
                                                         (3, 0.2), (4, 0.1))]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert [(r["it"], r["pos_err_m"]) for r in read_metrics(tmp_path)] == [(0, 0.5), (1, 0.4), (2, 0.3), (3, 0.2),
                                                                           (4, 0.1)]
    # The committed results keep them gzipped: the same rows.
    packed = tmp_path / "packed"
    packed.mkdir()
    (packed / "metrics.jsonl.gz").write_bytes(gzip.compress((tmp_path / "metrics.jsonl").read_bytes()))
    assert read_metrics(packed) == read_metrics(tmp_path)
    with pytest.raises(FileNotFoundError, match="umi wbc train"):
        read_metrics(tmp_path / "nowhere")


def test_a_run_trained_in_chunks_writes_one_tensorboard_events_file(toss_file, tmp_path, monkeypatch):
    from umi_wbc.train import train as train_module

    def one_iteration_chunks(**kwargs):  # a chunk (and a rsl-rl learn() call) per iteration
        return {**ppo_config(**kwargs), "save_interval": 1}

    ppo_config = train_module.ppo_config
    monkeypatch.setattr(train_module, "ppo_config", one_iteration_chunks)
    train_module.train(toss_file, tmp_path / "run", iterations=3, num_envs=2, device="cpu", num_steps_per_env=4)
    run = tmp_path / "run"
    assert {p.name for p in run.glob("model_*.pt")} >= {"model_0.pt", "model_1.pt", "model_2.pt"}  # three chunks
    events = list(run.glob("events.out.tfevents.*"))
    assert len(events) == 1  # rsl-rl alone opens one writer per learn() call
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    written = EventAccumulator(str(events[0]))
    written.Reload()  # and the one writer went on through every chunk, to the end
    assert [e.step for e in written.Scalars(written.Tags()["scalars"][0])] == [0, 1, 2]
    assert len((run / "metrics.jsonl").read_text().splitlines()) == 3


def test_training_time_to_a_checkpoint_sums_each_processs_clock_from_the_metrics(tmp_path):
    from umi_wbc.train.train import metrics_wall_s

    # Iterations 0-1, then resumed from model_1 (the killed process's later rows dropped, as train() drops them):
    # the resumed process's clock starts again.
    rows = [(0, 10.0), (1, 20.0), (2, 5.0), (3, 15.0), (4, 25.0)]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps({"it": it, "wall_s": s}) + "\n" for it, s in rows))
    assert metrics_wall_s(tmp_path, 1) == pytest.approx(20.0)
    assert metrics_wall_s(tmp_path, 3) == pytest.approx(20.0 + 15.0)
    assert metrics_wall_s(tmp_path, 4) == pytest.approx(20.0 + 25.0)
    assert metrics_wall_s(tmp_path, 5) is None and metrics_wall_s(tmp_path / "none", 1) is None
    # The curves' wall-clock axis (umi wbc curves --wall-clock) is the same sum, row by row.
    from umi_wbc.train.curves import read_metrics, run_wall_s

    assert run_wall_s(read_metrics(tmp_path)) == pytest.approx([10.0, 20.0, 25.0, 35.0, 45.0])
    # Rows that name their process: a resumed chunk whose first row took longer than the last row before it
    # (one-iteration chunks on a loaded machine) is still a new process.
    rows = [(0, 0.6, 100.0), (1, 0.7, 200.0), (2, 0.8, 300.0)]
    (tmp_path / "metrics.jsonl").write_text("".join(
        json.dumps({"it": it, "wall_s": s, "process_start_unix_s": p}) + "\n" for it, s, p in rows))
    assert metrics_wall_s(tmp_path, 2) == pytest.approx(0.6 + 0.7 + 0.8)


def test_a_runs_checkpoint_exports_from_the_cli_with_its_training_and_the_eval_records_it(toss_file, tmp_path):
    from helpers import umi_cli

    from umi_wbc.train.train import train

    run = tmp_path / "run"
    first = train(toss_file, run, iterations=1, num_envs=2, device="cpu", num_steps_per_env=4)
    # The second chunk on more envs (as a run continued on another machine may be): the steps count each chunk's.
    second = train(toss_file, run, iterations=1, num_envs=3, device="cpu", num_steps_per_env=4,
                   resume=run / "model_0.pt")
    assert second["env_steps"] == 1 * 4 * 2 + 1 * 4 * 3
    # The run's set is elsewhere on this machine (as a GPU run's /tmp path is): refused, then given.
    moved = tmp_path / "moved.npz"
    toss_file.rename(moved)
    try:
        refused = umi_cli("wbc", "export", str(run), "-o", str(tmp_path / "ctrl"), timeout_s=120)
        assert refused.returncode != 0 and "--trajectories" in refused.stderr + refused.stdout
        out = umi_cli("wbc", "export", str(run), "-t", str(moved), "-o", str(tmp_path / "ctrl"), timeout_s=300)
    finally:
        moved.rename(toss_file)
    assert out.returncode == 0, out.stderr
    meta = json.loads((tmp_path / "ctrl" / "controller.json").read_text())
    assert meta["iterations"] == 2 and meta["checkpoint"].endswith("model_1.pt")  # the last one by default
    assert meta["env_steps"] == second["env_steps"] and meta["trajectories"] == str(toss_file)  # the run's own set
    assert meta["train_wall_s"] == pytest.approx(first["wall_s"] + second["wall_s"], rel=0.2, abs=0.5)
    ev = umi_cli("wbc", "eval", "-c", str(tmp_path / "ctrl"), "-t", str(toss_file), "--episodes", "2",
                 "--seconds", "0.2", "--json", timeout_s=300)
    assert ev.returncode == 0, ev.stderr
    r = json.loads(ev.stdout.strip().splitlines()[-1])
    assert r["train"] == {k: meta[k] for k in ("variant", "iterations", "env_steps", "train_wall_s", "trajectories",
                                               "checkpoint")}
    assert umi_cli("wbc", "export", str(tmp_path / "nowhere"), timeout_s=60).returncode != 0


def test_a_run_whose_rows_predate_their_env_steps_resumes_from_its_last_chunks_record(toss_file, tmp_path):
    from umi_wbc.train.train import train

    run = tmp_path / "run"
    first = train(toss_file, run, iterations=1, num_envs=3, device="cpu", num_steps_per_env=4)
    # The rows as they were before they carried env_steps (the runs of 2026-12-24 and earlier).
    rows = [json.loads(r) for r in (run / "metrics.jsonl").read_text().splitlines()]
    (run / "metrics.jsonl").write_text("".join(json.dumps({k: v for k, v in r.items() if k != "env_steps"}) + "\n"
                                               for r in rows))
    second = train(toss_file, run, iterations=1, num_envs=2, device="cpu", num_steps_per_env=4,
                   resume=run / "model_0.pt")
    assert first["env_steps"] == 1 * 4 * 3 and second["env_steps"] == first["env_steps"] + 1 * 4 * 2


DEFAULT_CONTROLLER = Path(__file__).resolve().parents[1] / "services" / "wbc" / "controllers" / "default"


def test_a_warm_start_takes_a_controllers_actor_and_its_first_iterations_train_the_new_critic_alone(toss_file,
                                                                                                     tmp_path):
    from umi_wbc.train.train import train

    meta0 = json.loads((DEFAULT_CONTROLLER / "controller.json").read_text())
    start = meta0["iterations"]
    result = train(toss_file, tmp_path / "warm", iterations=2, num_envs=2, device="cpu", num_steps_per_env=4,
                   init_from=DEFAULT_CONTROLLER, critic_warmup_iterations=1, init_std=0.3)
    assert result["iterations"] == start + 2  # the controller's iterations count on
    exported = torch.jit.load(str(DEFAULT_CONTROLLER / "controller.pt")).state_dict()
    # weights_only=False: rsl-rl's checkpoint holds plain Python "infos"; this run wrote it just now.
    warmed = torch.load(tmp_path / "warm" / f"model_{start}.pt", weights_only=False)
    after = torch.load(tmp_path / "warm" / f"model_{start + 1}.pt", weights_only=False)
    actor = warmed["actor_state_dict"]
    mlp_keys = [k for k in exported if k.startswith("mlp.")]
    assert mlp_keys and all(torch.equal(actor[k], exported[k]) for k in mlp_keys)  # frozen through the warm-up
    # Adam kept moments for the critic's parameters alone in the warm-up (the actor's had no gradient), and
    # for the actor's too once it trains.
    n_actor = len(actor)  # the MLP's weights and the noise std (no observation normaliser in this one)
    assert len(warmed["optimizer_state_dict"]["state"]) == len(after["optimizer_state_dict"]["state"]) - n_actor
    assert not all(torch.equal(after["actor_state_dict"][k], exported[k]) for k in mlp_keys)
    meta = json.loads((tmp_path / "warm" / "controller.json").read_text())
    assert meta["iterations"] == start + 2 and meta["env_steps"] == meta0["env_steps"] + 2 * 4 * 2
    assert meta["train_wall_s"] == pytest.approx(meta0["train_wall_s"] + result["wall_s"])
    assert meta["init_from"] == str(DEFAULT_CONTROLLER) and meta["critic_warmup_iterations"] == 1
    # Another observation layout is refused with what differs named; so is a warm start that is also a resume.
    with pytest.raises(LayoutMismatch, match="target_times_s"):
        train(toss_file, tmp_path / "other", variant="no_preview", iterations=1, num_envs=2, device="cpu",
              num_steps_per_env=4, init_from=DEFAULT_CONTROLLER)
    with pytest.raises(ValueError, match="not both"):
        train(toss_file, tmp_path / "both", iterations=1, num_envs=2, device="cpu", init_from=DEFAULT_CONTROLLER,
              resume=tmp_path / "warm" / f"model_{start}.pt")
