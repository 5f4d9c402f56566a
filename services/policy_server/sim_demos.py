"""Simulated demonstrations in UMI's dataset format: scripted motions, seen from the wrist camera in our scene.

A UMI demonstration is a hand-held gripper with a camera moving through a scene; so is this: each episode is
a trajectory of ``umi traj generate`` (toss, pick, push, reorient), seen by the robot's own wrist camera with the
robot moved rigidly so that its TCP follows the motion, in the simulator's scene (floor, table), sampled at
UMI's 59.94 fps and rendered headless. Of the robot only the camera's link and what hangs on it are drawn (the
gripper in the corner of the view, as a UMI GoPro sees its fingers and as the wrist camera sees them in the
loop); the rest of it is hidden. It is written with umi_traj.replay_buffer as UMI lays a dataset out: TCP pose
(position, rotation vector) in the task frame, gripper width, start and end poses, JPEG-XL frames.

Placement: the trajectories' frame is the training's (the robot's base starts 0.5 m behind its origin,
umi_wbc.train.config.EnvConfig.base_start_m), so in the scene, where the robot stands at the origin, the task
frame sits at base_start's offset ahead of it.
"""

from __future__ import annotations

import contextlib
import multiprocessing
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from umi_policy.pose_repr import pose_from_quat
from umi_sim.model import RobotModel  # first: umi_sim chooses headless EGL before MuJoCo is imported
from umi_traj.generators import generate
from umi_traj.replay_buffer import UMI_FPS, ReplayBufferWriter, encode_frames
from umi_traj.rotations import quat_from_matrix, quat_to_rotvec
from umi_traj.trajset import resample

HIDDEN_GROUP = 5  # a geom group the default visual options do not draw
TASK_ORIGIN_IN_WORLD_M = np.array([0.5, 0.0, 0.0])  # = -EnvConfig.base_start_m in x: robot at the world origin


def _subtree(body) -> list:
    """An MjSpec body and all its descendants."""
    out = [body]
    for child in body.bodies:
        out += _subtree(child)
    return out


class DemoRenderer:
    """The scene seen by the robot's own wrist camera, with the robot moved rigidly (the arm at its home pose) so
    that its TCP is at the demonstration's pose, and every robot geom hidden except those of the camera's link
    and below: the gripper in view as a UMI GoPro sees its fingers (and as the wrist camera sees them in the
    loop), no robot otherwise."""

    def __init__(self, image_px: int):
        import mujoco

        robot = RobotModel()
        self.robot = robot
        spec = mujoco.MjSpec.from_file(str(robot.spec.scene_path))
        m = robot.mj
        base = m.body(m.jnt_bodyid[0]).name  # the floating base: its subtree is the robot
        camera_link = m.body(m.cam_bodyid[robot.camera_id]).name
        shown = {b.name for b in _subtree(spec.body(camera_link))}
        for body in _subtree(spec.body(base)):
            if body.name not in shown:
                for geom in body.geoms:
                    geom.group = HIDDEN_GROUP
        self.mj = spec.compile()
        self.data = mujoco.MjData(self.mj)
        self.data.qpos[:] = robot.home_qpos
        mujoco.mj_kinematics(self.mj, self.data)
        # The home pose: the TCP and the base in the world; the robot is then moved as one rigid body.
        self._base_home = np.eye(4)
        self._base_home[:3, :3] = self.data.xmat[m.jnt_bodyid[0]].reshape(3, 3)
        self._base_home[:3, 3] = self.data.xpos[m.jnt_bodyid[0]]
        tcp_home = np.eye(4)
        tcp_home[:3, :3] = self.data.site_xmat[robot.tcp_site_id].reshape(3, 3)
        tcp_home[:3, 3] = self.data.site_xpos[robot.tcp_site_id]
        self._tcp_to_base = np.linalg.inv(tcp_home) @ self._base_home
        vis = self.mj.vis.global_
        if image_px > min(vis.offwidth, vis.offheight):
            raise ValueError(f"image size {image_px} px exceeds the scene's offscreen buffer "
                             f"{vis.offwidth}x{vis.offheight}")
        self.renderer = mujoco.Renderer(self.mj, image_px, image_px)

    def render(self, tcp_in_task: np.ndarray) -> np.ndarray:
        import mujoco

        world = tcp_in_task.copy()
        world[:3, 3] += TASK_ORIGIN_IN_WORLD_M
        base = world @ self._tcp_to_base
        self.data.qpos[:3] = base[:3, 3]  # the free joint: position, then orientation (w, x, y, z)
        self.data.qpos[3:7] = quat_from_matrix(base[:3, :3])
        mujoco.mj_kinematics(self.mj, self.data)
        mujoco.mj_camlight(self.mj, self.data)
        self.renderer.update_scene(self.data, camera=self.robot.spec.camera.name)
        return self.renderer.render().copy()

    def close(self) -> None:
        self.renderer.close()


_worker_renderer: DemoRenderer | None = None


def _start_worker(image_px: int) -> None:
    global _worker_renderer
    _worker_renderer = DemoRenderer(image_px)


def _episode(job: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]) -> dict:
    """One demonstration: the motion resampled at ``fps``, rendered and JPEG-XL-encoded (in the worker: encoding
    is the slow part), with UMI's low-dim keys."""
    time_s, pos_m, quat_wxyz, width_m, fps = job
    t = np.arange(int(np.floor(time_s[-1] * fps)) + 1) / fps
    s = resample(time_s, pos_m, quat_wxyz, width_m, t)
    poses = pose_from_quat(s.pos_m, s.quat_wxyz)
    frames = encode_frames(np.stack([_worker_renderer.render(p) for p in poses]))
    rotvec = quat_to_rotvec(quat_from_matrix(poses[:, :3, :3]))
    start = np.concatenate((s.pos_m[0], rotvec[0]))
    end = np.concatenate((s.pos_m[-1], rotvec[-1]))
    n = len(t)
    return {"robot0_eef_pos": s.pos_m, "robot0_eef_rot_axis_angle": rotvec,
            "robot0_gripper_width": s.gripper_width_m[:, None],
            "robot0_demo_start_pose": np.repeat(start[None], n, 0),
            "robot0_demo_end_pose": np.repeat(end[None], n, 0), "camera0_rgb": frames}


@contextlib.contextmanager
def _rendered(jobs: list, image_px: int, workers: int) -> Iterator:
    """The jobs' episodes in order: here (one worker) or from a pool of processes."""
    if workers == 1:
        _start_worker(image_px)
        try:
            yield map(_episode, jobs)
        finally:
            _worker_renderer.close()
        return
    # spawn, not fork: a forked child would share the parent's MuJoCo/EGL state.
    with multiprocessing.get_context("spawn").Pool(min(workers, len(jobs)), initializer=_start_worker,
                                                   initargs=(image_px,)) as pool:
        yield pool.imap(_episode, jobs)


def generate_demos(kind: str, count: int, out: str | Path, *, seed: int = 0, image_px: int = 224,
                   duration_s: float | None = None, fps: float = UMI_FPS, workers: int = 1,
                   progress=None) -> Path:
    """``count`` demonstrations of ``kind`` into ``out`` (a dataset.zarr.zip), rendered and encoded by
    ``workers`` processes (each with its own headless renderer), written in order one at a time: the same
    dataset for any number of workers, and memory for a few episodes, not the whole set."""
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    ts = generate(kind, count=count, seed=seed, duration_s=duration_s)
    jobs = [(tr.time_s, tr.pos_m, tr.quat_wxyz, tr.gripper_width_m, fps) for tr in (ts[k] for k in range(len(ts)))]
    with ReplayBufferWriter(out) as writer, _rendered(jobs, image_px, workers) as episodes:
        for done, ep in enumerate(episodes, 1):
            writer.append(ep)
            if progress is not None:
                progress(done, len(jobs))
    return Path(out)
