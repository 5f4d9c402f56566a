"""Training samples from a UMI dataset.zarr.zip, in UMI's observation and action representation.

A sample is anchored at a frame i of an episode (the "current" observation). With ds = the task's down-sampling
(frames per policy step):

    low-dim obs   frames i - (h - 1 - k) ds, k < proprio horizon h (clamped at the episode start)
    images        the same with the image horizon
    actions       frames i + j ds, j < output steps (clamped at the episode end)

and, as UMI's dataset builds them (facts/umi-formats.md, "relative" representation):

    robot0_eef_pos                        positions relative to the current pose T_cur (T_rel = inv(T_cur) T)
    robot0_eef_rot_axis_angle             the relative rotations as 6D
    robot0_gripper_width                  as recorded (m)
    robot0_eef_rot_axis_angle_wrt_start   the rotation relative to the episode's start pose, 6D
    camera0_rgb                           (T, 3, H, W) float in [0, 1]
    action                                relative pose (position, 6D) + gripper width: (output steps, 10)

A choice: observations are taken at the anchor frame's own time (no per-sensor latency shift, UMI's
``latency_steps``): our simulated demonstrations have none, and a dataset with known latencies can shift its
arrays before training.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from umi_policy.pose_repr import ROT6D, low_dim_obs, pose_from_rotvec, relative, to_action
from umi_traj.replay_buffer import ReplayBufferError, episode_bounds, open_replay_buffer

LOW_DIM_KEYS = ("robot0_eef_pos", "robot0_eef_rot_axis_angle", "robot0_gripper_width",
                "robot0_eef_rot_axis_angle_wrt_start")
LOW_DIM_SIZES = {"robot0_eef_pos": 3, "robot0_eef_rot_axis_angle": 6, "robot0_gripper_width": 1,
                 "robot0_eef_rot_axis_angle_wrt_start": 6}


class UmiDataset(torch.utils.data.Dataset):
    def __init__(self, path: str | Path, *, image_keys: tuple[str, ...], image_horizon: int, proprio_horizon: int,
                 output_steps: int, down_sample_steps: int, low_dim_keys: tuple[str, ...] = LOW_DIM_KEYS,
                 episodes: list[int] | None = None):
        self.path = Path(path)
        self.image_keys, self.low_dim_keys = tuple(image_keys), tuple(low_dim_keys)
        self.image_horizon, self.proprio_horizon = image_horizon, proprio_horizon
        self.output_steps, self.ds = output_steps, down_sample_steps
        unknown = [k for k in self.low_dim_keys if k not in LOW_DIM_SIZES]
        if unknown:
            raise ValueError(f"unknown low-dim observation {unknown[0]!r}: use {', '.join(LOW_DIM_SIZES)}")
        with open_replay_buffer(self.path) as root:
            bounds = episode_bounds(root, self.path)
            data = root["data"]
            for key in ("robot0_eef_pos", "robot0_eef_rot_axis_angle", "robot0_gripper_width", *self.image_keys):
                if key not in data:
                    raise ReplayBufferError(f"{self.path} has no data/{key} (it has: {', '.join(data.array_keys())})")
            pose = pose_from_rotvec(np.asarray(data["robot0_eef_pos"][:], np.float64),
                                    np.asarray(data["robot0_eef_rot_axis_angle"][:], np.float64))
            width = np.asarray(data["robot0_gripper_width"][:], np.float64).reshape(len(pose), -1)[:, :1]
            start = None
            if "robot0_demo_start_pose" in data:
                s = np.asarray(data["robot0_demo_start_pose"][:], np.float64)
                start = pose_from_rotvec(s[:, :3], s[:, 3:6])
        self.pose, self.width = pose, width
        chosen = range(len(bounds)) if episodes is None else episodes
        self.bounds = [bounds[k] for k in chosen]
        # Each frame's episode start pose: the recorded demo_start_pose, or the episode's first frame.
        self.start_pose = np.empty_like(pose)
        for lo, hi in bounds:
            self.start_pose[lo:hi] = start[lo] if start is not None else pose[lo]
        self.index = np.concatenate([np.stack((np.arange(lo, hi), np.full(hi - lo, lo), np.full(hi - lo, hi)), 1)
                                     for lo, hi in self.bounds]) if self.bounds else np.zeros((0, 3), np.int64)
        self._root = None
        self._store_cm = None
        self._root_pid: int | None = None

    def __len__(self) -> int:
        return len(self.index)

    def _frames(self, i: int, lo: int, hi: int, steps: int, forward: bool) -> np.ndarray:
        k = np.arange(steps)
        idx = i + k * self.ds if forward else i - (steps - 1 - k) * self.ds
        return np.clip(idx, lo, hi - 1)

    def low_dim(self, i: int, lo: int, hi: int) -> tuple[dict[str, np.ndarray], np.ndarray]:
        obs_idx = self._frames(i, lo, hi, self.proprio_horizon, forward=False)  # the last one is i itself
        t_cur = self.pose[i]
        obs = low_dim_obs(self.pose[obs_idx], self.width[obs_idx, 0], self.start_pose[i])
        act_idx = self._frames(i, lo, hi, self.output_steps, forward=True)
        action = to_action(relative(t_cur, self.pose[act_idx]), self.width[act_idx, 0])
        return {k: obs[k] for k in self.low_dim_keys}, action

    def _images(self, key: str, idx: np.ndarray) -> np.ndarray:
        # One open store per process: a data-loader worker forked after this process read images would share
        # its zip file's offset (reads interleaved across processes fail their CRC checks).
        if self._root is None or self._root_pid != os.getpid():
            self._store_cm = open_replay_buffer(self.path)
            self._root = self._store_cm.__enter__()
            self._root_pid = os.getpid()
        frames = self._root["data"][key].get_orthogonal_selection((idx,))  # (T, H, W, 3) uint8
        return np.ascontiguousarray(frames.transpose(0, 3, 1, 2), dtype=np.float32) / 255.0

    def __getitem__(self, n: int) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        i, lo, hi = (int(v) for v in self.index[n])
        obs, action = self.low_dim(i, lo, hi)
        out = {k: torch.from_numpy(v.astype(np.float32)) for k, v in obs.items()}
        img_idx = self._frames(i, lo, hi, self.image_horizon, forward=False)
        for key in self.image_keys:
            out[key] = torch.from_numpy(self._images(key, img_idx))
        return out, torch.from_numpy(action.astype(np.float32))

    def __getstate__(self):  # DataLoader workers open their own store
        state = dict(self.__dict__)
        state["_root"] = state["_store_cm"] = None
        return state

    def low_dim_stats(self, max_samples: int = 4000, seed: int = 0) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """Low-dim observations and actions of up to max_samples anchors (for fitting the normaliser)."""
        rng = np.random.default_rng(seed)
        pick = rng.choice(len(self), size=min(len(self), max_samples), replace=False)
        obs, acts = {k: [] for k in self.low_dim_keys}, []
        for n in pick:
            o, a = self.low_dim(*(int(v) for v in self.index[n]))
            for k, v in o.items():
                obs[k].append(v)
            acts.append(a)
        return {k: np.stack(v) for k, v in obs.items()}, np.stack(acts)


def fit_normalizer(normalizer, dataset: UmiDataset, action_rotation: str = "identity") -> None:
    """UMI's normalisers: positions and widths range-normalised, 6D rotations and images identity.

    ``action_rotation="range"`` range-normalises the action's 6D rotation too (not UMI's choice): any output of
    the network then decodes to a rotation within the demonstrated ones, which bounds what a briefly trained
    policy can command (UMI's identity leaves an untrained policy's rotations arbitrary)."""
    if action_rotation not in ("identity", "range"):
        raise ValueError(f"action_rotation is 'identity' or 'range', not {action_rotation!r}")
    obs, actions = dataset.low_dim_stats()
    for key, values in obs.items():
        t = torch.from_numpy(values).float()
        if "rot" in key:
            normalizer.set_identity(key, t.shape[-1], t)
        else:
            normalizer.fit_range(key, t)
    normalizer.fit_range("action", torch.from_numpy(actions).float(),
                         identity_dims=ROT6D if action_rotation == "identity" else None)
    for key in dataset.image_keys:
        normalizer.set_identity(key, 1)
