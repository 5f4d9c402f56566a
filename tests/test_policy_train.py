"""Policy data and training (issue 6, item 3, the parts done): samples from a UMI dataset.zarr.zip in UMI's
relative representation, and `umi policy train` on the CPU writing a checkpoint that our loader reads.

The dataset here is written with umi_traj.replay_buffer exactly as UMI lays one out (JPEG-XL frames): scripted
reaches, each a minimum-jerk move of the gripper from a random start to a random goal, closing at the end."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from umi_policy.dataset import UmiDataset
from umi_policy.pose_repr import pose_from_quat, pose_from_rotvec
from umi_policy.umi_ckpt import load_policy, read_checkpoint
from umi_traj.replay_buffer import write_replay_buffer
from umi_traj.rotations import quat_from_rotvec, quat_to_matrix

IMAGE_PX = 16


def reach_episodes(n: int = 8, frames: int = 90, seed: int = 0, span_m: float = 0.2,
                   rot_sigma_rad: float = 0.3) -> list[dict[str, np.ndarray]]:
    """Minimum-jerk reaches between random poses (positions within +-span_m per axis), random images."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 1.0, frames)
    blend = 10 * s**3 - 15 * s**4 + 6 * s**5  # minimum jerk
    episodes = []
    for _ in range(n):
        p0, p1 = rng.uniform(-span_m, span_m, 3), rng.uniform(-span_m, span_m, 3)
        r0, r1 = rng.normal(0, rot_sigma_rad, 3), rng.normal(0, rot_sigma_rad, 3)
        pos = p0 + blend[:, None] * (p1 - p0)
        rot = r0 + blend[:, None] * (r1 - r0)
        width = np.where(s < 0.8, 0.08, 0.02)[:, None]
        img = rng.integers(0, 255, size=(frames, IMAGE_PX, IMAGE_PX, 3), dtype=np.uint8)
        start = np.repeat(np.concatenate((pos[0], rot[0]))[None], frames, axis=0)
        episodes.append({"robot0_eef_pos": pos, "robot0_eef_rot_axis_angle": rot, "robot0_gripper_width": width,
                         "robot0_demo_start_pose": start, "robot0_demo_end_pose": start, "camera0_rgb": img})
    return episodes


def bounded_reach_checkpoint(d: Path, span_m: float = 0.02) -> Path:
    """A small low-dim diffusion policy (cup task) trained for 60 CPU steps on reaches of +-span_m, with its action
    rotations range-normalised: whatever it learnt, its targets stay within a few cm and degrees of the TCP, so
    the WBC follows it (with UMI's identity normalisation of the 6D rotation, so brief a training leaves its
    rotations arbitrary: 1-3 rad off). For the tests that run a diffusion server in a stack. Each chunk starts
    at the TCP, so followed for long its targets drift (a random walk of a few cm/s: it sees only where it has
    been, relative to where it is)."""
    from umi_policy.train import train

    write_replay_buffer(d / "reach.zarr.zip", reach_episodes(span_m=span_m, rot_sigma_rad=0.05))
    r = train(d / "reach.zarr.zip", d / "run", task="cup", cameras=(), steps=60, batch_size=32, lr=1e-3,
              device="cpu", model_overrides={"down_dims": (32, 64)}, action_rotation="range")
    return Path(r["checkpoint"])


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("umi") / "dataset.zarr.zip"
    episodes = reach_episodes()
    write_replay_buffer(path, episodes)
    return path, episodes


def test_samples_are_in_umis_relative_representation(dataset):
    path, episodes = dataset
    ds = UmiDataset(path, image_keys=("camera0_rgb",), image_horizon=2, proprio_horizon=4, output_steps=16,
                    down_sample_steps=3)
    assert len(ds) == sum(len(e["robot0_eef_pos"]) for e in episodes)
    obs, action = ds[40]  # episode 0, frame 40
    assert obs["robot0_eef_pos"].shape == (4, 3) and obs["robot0_eef_rot_axis_angle"].shape == (4, 6)
    assert obs["camera0_rgb"].shape == (2, 3, IMAGE_PX, IMAGE_PX) and action.shape == (16, 10)
    identity6 = torch.tensor([1.0, 0, 0, 0, 1, 0])
    # The current (last) observation is the reference pose: zero position, identity rotation; so is action 0.
    assert obs["robot0_eef_pos"][-1].abs().max() < 1e-6
    assert torch.allclose(obs["robot0_eef_rot_axis_angle"][-1], identity6, atol=1e-6)
    assert action[0, :3].abs().max() < 1e-6 and torch.allclose(action[0, 3:9], identity6, atol=1e-6)
    # Action j is frame 40 + 3 j relative to frame 40: check one against the raw arrays.
    e = episodes[0]

    def pose(i):
        t = np.eye(4)
        t[:3, :3] = quat_to_matrix(quat_from_rotvec(e["robot0_eef_rot_axis_angle"][i]))
        t[:3, 3] = e["robot0_eef_pos"][i]
        return t

    rel = np.linalg.inv(pose(40)) @ pose(40 + 3 * 5)
    assert np.allclose(action[5, :3].numpy(), rel[:3, 3], atol=1e-5)
    assert action[5, 9] == pytest.approx(float(e["robot0_gripper_width"][55, 0]))
    # Observation k is frame 40 - 3 (3 - k); the image frames are the recorded ones (JPEG-XL near-lossless).
    assert np.allclose(obs["robot0_eef_pos"][0].numpy(), (np.linalg.inv(pose(40)) @ pose(31))[:3, 3], atol=1e-5)
    assert (obs["camera0_rgb"][1].permute(1, 2, 0).numpy() * 255 - e["camera0_rgb"][40]).__abs__().mean() < 8
    # Clamped at the episode's ends; the start-relative rotation is the identity at the first frame.
    first, _ = ds[0]
    assert torch.allclose(first["robot0_eef_pos"], torch.zeros(4, 3), atol=1e-6)
    assert torch.allclose(first["robot0_eef_rot_axis_angle_wrt_start"][-1], identity6, atol=1e-6)
    _, last = ds[89]
    assert torch.allclose(last[1:], last[:1].expand(15, 10), atol=1e-6)  # the episode ended: hold the last pose


def test_cli_trains_a_low_dim_policy_whose_checkpoint_loads(dataset, tmp_path):
    from helpers import umi_cli

    path, _ = dataset
    out = umi_cli("policy", "train", str(path), "-o", str(tmp_path / "run"), "--task", "cup", "--cameras", "",
                  "--down-dims", "32,64", "--steps", "120", "--batch-size", "32", "--lr", "1e-3", "--device", "cpu",
                  "--json", timeout_s=600)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["steps"] == 120 and result["val_episodes"] == 1 and result["down_sample_steps"] == 12
    rows = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert rows[0]["train_loss"] > rows[-1]["train_loss"], (rows[0], rows[-1])
    print({"first_train_loss": rows[0]["train_loss"], "last_train_loss": rows[-1]["train_loss"],
           "val_loss": result["final_val_loss"], **result["final_action_errors"]})
    # The open-loop errors of the EMA weights on validation samples, in the last row and the result.
    errors = result["final_action_errors"]
    assert set(errors) == {"val_pos_err_m", "val_first_step_pos_err_m", "val_orn_err_deg", "val_width_err_m"}
    assert all(np.isfinite(v) and v >= 0 for v in errors.values()) and set(errors) <= set(rows[-1])
    ckpt = read_checkpoint(result["checkpoint"])
    assert ckpt.policy_cfg.horizon == 16 and ckpt.policy_cfg.low_dim_obs["robot0_eef_pos"] == (3, 2)  # cup
    assert ckpt.cfg["serving"] == {"executed_steps": 8, "frequency_hz": 5.0}
    training = ckpt.cfg["training"]  # eval's 'val' reads the split from here; a resumed run its step
    assert training["val_episodes"] == [7] and training["episodes"] == 8 and training["step"] == 120
    policy = load_policy(result["checkpoint"])
    ds = UmiDataset(path, image_keys=(), image_horizon=1, proprio_horizon=2, output_steps=16, down_sample_steps=12)
    obs, _ = ds[10]
    act = policy.predict_action({k: v[None] for k, v in obs.items()}, generator=torch.Generator().manual_seed(0))
    assert act.shape == (1, 16, 10) and torch.isfinite(act).all()
    # `umi policy eval`: the same open-loop errors, on the same validation episode, from the checkpoint file.
    ev = umi_cli("policy", "eval", result["checkpoint"], str(path), "--samples", "32", "--json", timeout_s=300)
    assert ev.returncode == 0, ev.stderr
    ev = json.loads(ev.stdout.strip().splitlines()[-1])
    assert ev["episodes"] == [7] and ev["executed_steps"] == 8 and ev["weights"] == "ema"
    for k in ("pos_err_m", "first_step_pos_err_m", "orn_err_deg", "width_err_m"):  # same samples, noise, weights
        assert np.isfinite(ev[k]) and ev[k] == pytest.approx(errors[f"val_{k}"], rel=1e-4, abs=1e-7), k
    assert ev["hold_pos_err_m"] > 0.0 and ev["hold_orn_err_deg"] > 0.0  # the reaches move and turn
    worse = umi_cli("policy", "eval", result["checkpoint"], str(path), "--episodes", "9", timeout_s=300)
    assert worse.returncode != 0 and "the dataset has episodes 0-7" in worse.stderr
    bad = umi_cli("policy", "train", str(tmp_path / "none.zarr.zip"), "--cameras", "", "--device", "cpu",
                  timeout_s=120)
    assert bad.returncode != 0 and "does not exist" in bad.stderr


def test_eval_takes_the_validation_split_the_checkpoint_recorded():
    from umi_policy.evaluate import _episodes

    assert _episodes("val", 40, [30, 31, 32]) == [30, 31, 32]  # not the default 10 % (36-39)
    assert _episodes("val", 40, None) == [36, 37, 38, 39]  # a checkpoint without a record: training's default
    assert _episodes("val", 40, []) == list(range(40))  # trained without a validation split
    with pytest.raises(ValueError, match="validated on episodes 30-32, which this dataset \\(20 episodes\\) lacks"):
        _episodes("val", 20, [30, 31, 32])


def test_action_errors_are_in_metres_and_degrees():
    from umi_policy.pose_repr import action_errors, to_action

    rel = np.tile(np.eye(4), (2, 16, 1, 1))  # two samples, 16 steps at the current pose
    demonstrated = to_action(rel, np.full((2, 16), 0.05))
    moved = rel.copy()
    moved[:, :, 0, 3] += 0.02  # 2 cm off in x everywhere
    moved[:, 8:, :3, :3] = quat_to_matrix(quat_from_rotvec(np.array([0.0, 0.0, np.pi / 2])))  # 90 deg from step 8
    predicted = to_action(moved, np.full((2, 16), 0.03))
    e = action_errors(predicted, demonstrated, steps=16)
    assert e["pos_err_m"] == pytest.approx(0.02) and e["first_step_pos_err_m"] == pytest.approx(0.02)
    assert e["orn_err_deg"] == pytest.approx(45.0) and e["width_err_m"] == pytest.approx(0.02)
    assert action_errors(predicted, demonstrated, steps=8)["orn_err_deg"] == pytest.approx(0.0, abs=1e-6)
    assert action_errors(demonstrated, demonstrated, steps=16)["pos_err_m"] == 0.0


def test_data_loader_workers_train_on_the_same_batches(dataset, tmp_path):
    from umi_policy.train import train

    path, _ = dataset
    losses = []
    for workers in (0, 2):
        out = tmp_path / f"w{workers}"
        train(path, out, task="cup", cameras=(), steps=6, batch_size=16, log_every=2, device="cpu",
              model_overrides={"down_dims": (32, 64)}, num_workers=workers)
        losses.append([json.loads(line)["train_loss"] for line in (out / "metrics.jsonl").read_text().splitlines()])
    assert len(losses[0]) == 3 and losses[0] == losses[1]


FORKED_READER = """
import os, sys, torch
from umi_policy.dataset import UmiDataset
ds = UmiDataset(sys.argv[1], image_keys=("camera0_rgb",), image_horizon=2, proprio_horizon=2, output_steps=16,
                down_sample_steps=3)
ds[0]  # this process opens the store
class Probe(torch.utils.data.Dataset):
    def __len__(self):
        return 2
    def __getitem__(self, i):
        ds[i]
        return torch.tensor([ds._root_pid, os.getpid()])
loader = torch.utils.data.DataLoader(Probe(), batch_size=2, num_workers=1, multiprocessing_context="fork")
pids = next(iter(loader))
print(int((pids[:, 0] == pids[:, 1]).all()), int(pids[0, 1] != os.getpid()))
"""


def test_each_process_reads_images_from_its_own_store(dataset):
    """A data-loader worker forked after this process read frames opens the dataset's zip again: sharing the
    parent's file (its offset) interleaves the reads of several processes, which then fail their CRC checks
    (seen on the GPU machine's 12 workers once training read its fixed evaluation batch first). The fork is made
    from a fresh interpreter: a fork of this test process, which has run threads, may hang (see train.py)."""
    import subprocess
    import sys

    path, _ = dataset
    out = subprocess.run([sys.executable, "-c", FORKED_READER, str(path)], capture_output=True, text=True,
                         timeout=120, check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["1", "1"]  # the worker read with its own store, and it was another process


def test_a_camera_policy_needs_timm_or_trains_with_it(dataset, tmp_path):
    from umi_policy.diffusion import PolicyConfigError
    from umi_policy.train import train

    path, _ = dataset
    try:
        import timm  # noqa: F401
    except Exception:
        with pytest.raises(PolicyConfigError, match="needs timm"):
            train(path, tmp_path / "run", task="cup", steps=2, device="cpu",
                  model_overrides={"encoder": "resnet18", "down_dims": (32, 64)})
        return
    result = train(path, tmp_path / "run", task="cup", steps=2, batch_size=4, device="cpu",
                   model_overrides={"encoder": "resnet18", "down_dims": (32, 64)})
    assert read_checkpoint(result["checkpoint"]).policy_cfg.rgb_keys == ("camera0_rgb",)


def test_simulated_demonstrations_are_a_umi_dataset_seen_from_the_wrist(tmp_path):
    from helpers import umi_cli

    from umi_traj.generators import GENERATOR_VERSION, generate
    from umi_traj.replay_buffer import UMI_FPS, open_replay_buffer

    def read(path):
        with open_replay_buffer(path) as root:
            return root["meta"]["episode_ends"][:], {k: root["data"][k][:] for k in root["data"].array_keys()}

    out = umi_cli("policy", "demos", "-o", str(tmp_path / "demos.zarr.zip"), "--kind", "pick", "--count", "2",
                  "--image-px", "32", "--duration", "2.5", timeout_s=300)
    assert out.returncode == 0, out.stderr
    ends, data = read(tmp_path / "demos.zarr.zip")
    with open_replay_buffer(tmp_path / "demos.zarr.zip") as root:  # what made it, on the root group
        made_by = dict(root.attrs)["umi_on_legs"]
    assert made_by["generator"] == {"name": "umi_traj.generators.pick", "version": GENERATOR_VERSION}
    assert made_by["trajectories"].startswith("umi traj generate --kind pick --count 2 --seed 0")
    assert not list(tmp_path.glob("*.partial"))  # the writer's working directory is gone
    # Two worker processes write the same dataset, in the same order.
    out = umi_cli("policy", "demos", "-o", str(tmp_path / "par.zarr.zip"), "--kind", "pick", "--count", "2",
                  "--image-px", "32", "--duration", "2.5", "--workers", "2", timeout_s=300)
    assert out.returncode == 0, out.stderr
    par_ends, par = read(tmp_path / "par.zarr.zip")
    assert list(par_ends) == list(ends) and sorted(par) == sorted(data)
    assert all(np.array_equal(par[k], data[k]) for k in data)
    n = int(np.floor(2.5 * UMI_FPS)) + 1
    assert list(ends) == [n, 2 * n] and data["camera0_rgb"].shape == (2 * n, 32, 32, 3)
    # Each motion played from the standing robot's TCP (both episodes start there) as the replay policy plays it:
    # the generated displacements and rotations, in the task frame.
    ts = generate("pick", count=2, seed=0, duration_s=2.5)  # each grasps its object before 2.5 s
    g = ts.sample(0, np.arange(n) / UMI_FPS)
    played = pose_from_rotvec(data["robot0_eef_pos"][:n], data["robot0_eef_rot_axis_angle"][:n])
    generated = pose_from_quat(g.pos_m, g.quat_wxyz)
    assert made_by["placement"] == "task_frame"
    assert np.allclose(played[:, :3, 3] - played[0, :3, 3], generated[:, :3, 3] - generated[0, :3, 3], atol=1e-5)
    def turned(poses):  # each pose's rotation from the start's, in the task frame
        return poses[:, :3, :3] @ poses[0, :3, :3].T

    assert np.allclose(turned(played), turned(generated), atol=1e-5)
    assert np.allclose(data["robot0_eef_pos"][0], data["robot0_eef_pos"][n], atol=1e-9)
    assert np.allclose(data["robot0_demo_start_pose"][n:, :3], data["robot0_eef_pos"][n], atol=1e-6)
    # Each pick's object (the scene's prop) rests where its TCP grasps it, as wide as the gripper closes on it.
    for k, (prop, info) in enumerate(zip(made_by["props"], ts.meta["trajectories"], strict=True)):
        assert prop["size_m"] == pytest.approx(info["params"]["object_width_m"])
        at_grasp = round(info["events_s"]["grasp_s"] * UMI_FPS) + k * n
        assert np.linalg.norm(np.array(prop["position_m"]) - data["robot0_eef_pos"][at_grasp]) < 0.01
    # The camera moves with the gripper: the views change along the demonstration and differ from the start.
    frames = data["camera0_rgb"][:n].astype(np.float32)
    assert np.abs(frames[-1] - frames[0]).mean() > 5.0
    assert frames.std() > 5.0  # not a blank image
    bad = umi_cli("policy", "demos", "-o", str(tmp_path / "x.zarr.zip"), "--kind", "dance", timeout_s=120)
    assert bad.returncode != 0 and "unknown kind" in bad.stderr


RENDER_BOTH = """
import mujoco, numpy as np
from umi_policy.sim_demos import DemoRenderer
r = DemoRenderer(64)
robot = r.robot
d = mujoco.MjData(robot.mj)
d.qpos[:] = robot.home_qpos
mujoco.mj_forward(robot.mj, d)
live = mujoco.Renderer(robot.mj, 64, 64)
live.update_scene(d, camera=robot.spec.camera.name)
tcp = np.eye(4)
tcp[:3, :3] = d.site_xmat[robot.tcp_site_id].reshape(3, 3)
tcp[:3, 3] = d.site_xpos[robot.tcp_site_id]
without_prop = r.render(tcp).astype(float)
print(np.abs(live.render().astype(float) - without_prop).mean())
# The prop (umi_sim.prop) 15 cm ahead of the TCP, placed as the simulator places it (umi_sim.camera's posing).
from umi_sim.prop import Prop
prop = Prop(tcp[:3, 3] + tcp[:3, :3] @ [0.0, 0.0, 0.15], size_m=0.05)
robot.mj.geom_size[robot.prop_geom_id] = prop.size_m / 2
d.mocap_pos[robot.prop_mocap_id], d.mocap_quat[robot.prop_mocap_id] = prop.pos_m, prop.quat_wxyz
mujoco.mj_kinematics(robot.mj, d)
mujoco.mj_camlight(robot.mj, d)
live.update_scene(d, camera=robot.spec.camera.name)
r.place_prop(prop.size_m)
with_prop = r.render(tcp, prop).astype(float)
changed = (np.abs(without_prop - with_prop).max(axis=-1) > 30).sum()
print(np.abs(live.render().astype(float) - with_prop).mean(), changed)
"""


def test_demonstrations_see_the_gripper_as_the_wrist_camera_does():
    """At the standing robot's TCP, a demonstration frame is the simulator's wrist-camera frame: the same camera,
    the gripper in view (the rest of the robot hidden is out of this view anyway), and with the prop in view the
    same cube in the same place. Run in a process of its own: MuJoCo picks its GL backend at import."""
    import os
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", RENDER_BOTH], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "MUJOCO_GL": "egl"})
    assert out.returncode == 0, out.stderr
    gripper, prop = out.stdout.strip().splitlines()[-2:]
    assert float(gripper) < 1.0  # mean abs difference, 0-255 levels
    same, changed = (float(v) for v in prop.split())
    assert same < 1.0
    assert changed >= 4  # pixels > 30 levels apart without it (the 5 cm cube 15 cm ahead covers ~3x3 of 64x64)


def test_training_resumes_from_its_checkpoint_in_chunks(dataset, tmp_path):
    from umi_policy.train import _cosine, train
    from umi_policy.umi_ckpt import read_checkpoint

    path, _ = dataset
    common = {"task": "cup", "cameras": (), "batch_size": 32, "lr": 1e-3, "log_every": 10, "eval_every": 20,
              "device": "cpu", "model_overrides": {"down_dims": (32, 64)}}
    first = train(path, tmp_path / "run", steps=40, **common)
    assert first["steps"] == 40 and first["resumed_from_step"] == 0
    saved = read_checkpoint(first["checkpoint"])
    assert saved.cfg["training"]["step"] == 40 and saved.optimizer_state is not None
    rows = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    second = train(path, tmp_path / "run", steps=80, resume=True, **common)
    assert second["steps"] == 80 and second["resumed_from_step"] == 40
    more = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in more] == [10, 20, 30, 40, 50, 60, 70, 80]  # appended, numbered on
    assert more[:4] == rows and more[4]["wall_s"] >= rows[-1]["wall_s"]
    # It went on from the trained weights (its first losses are near the first run's last, under a fresh
    # start's) on the one cosine schedule of 80 steps.
    assert more[4]["train_loss"] < min(rows[0]["train_loss"], 1.05 * rows[-1]["train_loss"]), (rows, more)
    assert more[4]["lr"] == pytest.approx(1e-3 * _cosine(49, 80, 8))
    assert read_checkpoint(second["checkpoint"]).cfg["training"]["step"] == 80
    # Refused, with the reason: done already; other settings; a checkpoint without training state.
    with pytest.raises(ValueError, match="already trained 80 steps"):
        train(path, tmp_path / "run", steps=80, resume=True, **common)
    with pytest.raises(ValueError, match=r"down_dims: \(32, 64\), now \(16, 32\)"):
        train(path, tmp_path / "run", steps=120, resume=True, **{**common, "model_overrides": {"down_dims": (16, 32)}})
    with pytest.raises(ValueError, match="does not exist"):
        train(path, tmp_path / "elsewhere", steps=120, resume=True, **common)


def test_a_new_run_starts_from_another_checkpoints_weights(dataset, tmp_path):
    """init_from (umi policy train --init-from): step 0 and a fresh optimiser, the other run's weights, and a
    normaliser fitted to this dataset, not the other's."""
    from umi_policy.train import train
    from umi_policy.umi_ckpt import read_checkpoint

    path, _ = dataset
    other = tmp_path / "other.zarr.zip"
    write_replay_buffer(other, reach_episodes(seed=1, span_m=0.05))
    common = {"task": "cup", "cameras": (), "batch_size": 32, "lr": 1e-3, "log_every": 10, "eval_every": 20,
              "device": "cpu", "model_overrides": {"down_dims": (32, 64)}}
    source = train(path, tmp_path / "source", steps=60, **common)
    fresh = train(other, tmp_path / "fresh", steps=10, **common)
    tuned = train(other, tmp_path / "tuned", steps=10, init_from=source["checkpoint"], **common)
    assert tuned["resumed_from_step"] == 0 and tuned["steps"] == 10

    def losses(run: str) -> list[float]:
        return [json.loads(line)["train_loss"] for line in (tmp_path / run / "metrics.jsonl").read_text().splitlines()]

    # It starts where the source ended (its first losses near the source's last), under a fresh start's on this
    # dataset (measured: 0.84 against the source's last 0.86 and a fresh start's 1.02).
    assert losses("tuned")[0] < min(losses("fresh")[0], 1.05 * losses("source")[-1]), (
        losses("tuned"), losses("fresh"), losses("source"))
    saved, src, new = (read_checkpoint(r["checkpoint"]) for r in (tuned, source, fresh))
    assert saved.cfg["training"]["init_from"] == str(source["checkpoint"])
    assert saved.cfg["training"]["step"] == 10 and "init_from" not in new.cfg["training"]
    # The normaliser is this dataset's (as a fresh run on it fits), not the source's.
    norm = {k: v for k, v in saved.state_dicts["model"].items() if k.startswith("normalizer.")}
    assert norm and all(torch.equal(v, new.state_dicts["model"][k]) for k, v in norm.items())
    assert any(not torch.equal(v, src.state_dicts["model"][k]) for k, v in norm.items())
    with pytest.raises(ValueError, match=r"down_dims: \(32, 64\), now \(16, 32\)"):
        train(other, tmp_path / "x", steps=10, init_from=source["checkpoint"],
              **{**common, "model_overrides": {"down_dims": (16, 32)}})
    with pytest.raises(ValueError, match="does not exist"):
        train(other, tmp_path / "x", steps=10, init_from=tmp_path / "none.ckpt", **common)
    with pytest.raises(ValueError, match="either resume"):
        train(other, tmp_path / "tuned", steps=20, resume=True, init_from=source["checkpoint"], **common)


def test_camera_training_validates_and_resumes_on_this_machines_device(dataset, tmp_path):
    """The whole training loop (augmentation, validation, action errors, checkpoint, resume) on the GPU where there
    is one: its first run there stopped at the first validation (a CPU noise generator fed to CUDA), which no CPU
    test could see. On the GPU machine: ``python -m pytest -q tests/test_policy_train.py -k device``."""
    from umi_policy.diffusion import SMALL_CNN
    from umi_policy.train import train

    path, _ = dataset
    device = "cuda:0" if torch.cuda.is_available() else "cpu"
    common = {"task": "cup", "batch_size": 8, "log_every": 2, "eval_every": 2, "device": device,
              "model_overrides": {"encoder": SMALL_CNN, "down_dims": (32, 64)}}
    first = train(path, tmp_path / "run", steps=4, **common)
    second = train(path, tmp_path / "run", steps=6, resume=True, **common)
    assert second["resumed_from_step"] == 4 and second["steps"] == 6 and second["val_episodes"] >= 1
    for r in (first, second):
        assert np.isfinite(r["final_val_loss"]) and all(np.isfinite(v) for v in r["final_action_errors"].values())
    assert read_checkpoint(second["checkpoint"]).policy_cfg.rgb_keys == ("camera0_rgb",)
