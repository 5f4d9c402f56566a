"""Simulated demonstrations in UMI's dataset format: scripted motions, seen from the wrist camera in our scene.

A UMI demonstration is a hand-held gripper with a camera moving through a scene; so is this: each episode is
a trajectory of ``umi traj generate`` (toss, pick, push, reorient), played by a free camera placed where the
robot's wrist camera would be for that TCP pose (the fixed TCP -> camera transform of the robot model), in the
simulator's scene (floor, table, cup; the robot is not drawn), sampled at UMI's 59.94 fps and
rendered headless. It is written with umi_traj.replay_buffer as UMI lays a dataset out: TCP pose (position,
rotation vector) in the task frame, gripper width, start and end poses, JPEG-XL frames.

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

CAMERA_BODY = "umi_demo_camera"
TASK_ORIGIN_IN_WORLD_M = np.array([0.5, 0.0, 0.0])  # = -EnvConfig.base_start_m in x: robot at the world origin


class DemoRenderer:
    """The scene with one more, free camera (a mocap body) with the wrist camera's optics."""

    def __init__(self, image_px: int):
        import mujoco

        robot = RobotModel()
        cam = robot.mj.camera(robot.spec.camera.name)
        spec = mujoco.MjSpec.from_file(str(robot.spec.scene_path))
        body = spec.worldbody.add_body(name=CAMERA_BODY, mocap=True)
        body.add_camera(name=CAMERA_BODY, fovy=float(cam.fovy[0]))
        self.mj = spec.compile()
        self.data = mujoco.MjData(self.mj)
        # The home pose: where the wrist camera is relative to the TCP (both on the arm's last link).
        home = mujoco.MjData(robot.mj)
        home.qpos[:] = robot.home_qpos
        mujoco.mj_kinematics(robot.mj, home)
        mujoco.mj_camlight(robot.mj, home)  # camera poses are computed here, not by mj_kinematics
        tcp = np.eye(4)
        tcp[:3, :3] = home.site_xmat[robot.tcp_site_id].reshape(3, 3)
        tcp[:3, 3] = home.site_xpos[robot.tcp_site_id]
        camera = np.eye(4)
        camera[:3, :3] = home.cam_xmat[robot.camera_id].reshape(3, 3)
        camera[:3, 3] = home.cam_xpos[robot.camera_id]
        self.tcp_to_camera = np.linalg.inv(tcp) @ camera
        self.data.qpos[:] = robot.home_qpos  # the mocap camera adds no degrees of freedom
        self._mocap = self.mj.body(CAMERA_BODY).mocapid[0]
        vis = self.mj.vis.global_
        if image_px > min(vis.offwidth, vis.offheight):
            raise ValueError(f"image size {image_px} px exceeds the scene's offscreen buffer "
                             f"{vis.offwidth}x{vis.offheight}")
        self.renderer = mujoco.Renderer(self.mj, image_px, image_px)
        # A UMI demonstration has no robot in it: the robot's geoms (visual group 1, collision group 2) are not
        # drawn, the scene's (group 0) are.
        self.scene_option = mujoco.MjvOption()
        self.scene_option.geomgroup[1] = self.scene_option.geomgroup[2] = 0

    def render(self, tcp_in_task: np.ndarray) -> np.ndarray:
        import mujoco

        world = tcp_in_task.copy()
        world[:3, 3] += TASK_ORIGIN_IN_WORLD_M
        cam = world @ self.tcp_to_camera
        self.data.mocap_pos[self._mocap] = cam[:3, 3]
        self.data.mocap_quat[self._mocap] = quat_from_matrix(cam[:3, :3])
        mujoco.mj_kinematics(self.mj, self.data)
        mujoco.mj_camlight(self.mj, self.data)
        self.renderer.update_scene(self.data, camera=CAMERA_BODY, scene_option=self.scene_option)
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
