"""Simulated demonstrations in UMI's dataset format: scripted motions, seen from the wrist camera in our scene.

A UMI demonstration is a hand-held gripper with a camera moving through a scene; so is this: each episode is
a trajectory of ``umi traj generate`` (toss, pick, push, reorient), seen by the robot's own wrist camera with the
robot moved rigidly so that its TCP follows the motion, in the simulator's scene (floor, table), sampled at
UMI's 59.94 fps and rendered headless. Of the robot only the camera's link and what hangs on it are drawn (the
gripper in the corner of the view, as a UMI GoPro sees its fingers and as the wrist camera sees them in the
loop); the rest of it is hidden. Where the motion grasps an object (a toss, a pick: its ``grasp_s`` event and
``object_width_m``), the scene's prop is that object (umi_sim.prop, the simulator's own rules): a cube of the
object's width where the TCP grasps it, in the fingers until the gripper opens, thrown after; so the wrist view
shows the task's phase, and the simulator's ``params.prop`` puts the same cube in the loop. Each episode's
placement is in the dataset's attrs (``umi_on_legs.props``). It is written with umi_traj.replay_buffer as UMI
lays a dataset out: TCP pose (position, rotation vector) in the task frame, gripper width, start and end poses,
JPEG-XL frames.

Placement: each motion is played from the TCP pose of the robot standing on the simulator's floor
(standing_tcp_in_world) as the replay policy plays it in the loop from the current TCP (its displacements and
rotations in the task frame: umi_traj.trajset.Anchor; a dataset whose attrs lack umi_on_legs.placement =
"task_frame", rendered before 2026-12-24, played it in the TCP's frame, which turned every motion by the
difference between its start orientation and the standing TCP's), and recorded in the world frame, which is
the task frame of sim-in-the-loop (sim odometry): a policy trained on them starts from the view the robot has
when it starts tracking.
"""

from __future__ import annotations

import contextlib
import multiprocessing
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from umi_policy.pose_repr import pose_from_quat
from umi_sim.model import RobotModel  # first: umi_sim chooses headless EGL before MuJoCo is imported
from umi_sim.prop import PROP_BODY, Prop
from umi_traj.generators import generate
from umi_traj.replay_buffer import UMI_FPS, ReplayBufferWriter, encode_frames
from umi_traj.rotations import quat_from_matrix, quat_to_rotvec
from umi_traj.trajset import Anchor, resample

HIDDEN_GROUP = 5  # a geom group the default visual options do not draw


def _pose(xpos: np.ndarray, xmat: np.ndarray) -> np.ndarray:
    """MuJoCo's position (3) and flattened rotation matrix (9) of a body or site -> 4x4."""
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = xmat.reshape(3, 3), xpos
    return t


def standing_tcp_in_world(robot: RobotModel) -> np.ndarray:
    """Where the TCP is (4x4, world) when the robot stands at its default pose on the simulator's floor, as
    the sim-in-the-loop robot stands before it tracks (there the task frame is the world: sim odometry)."""
    import mujoco

    from umi_sim.backend import make_backend

    sim = make_backend("mujoco", robot)  # PD towards the default pose from reset on
    sim.settle()  # as the simulator service's robot starts (its settle_s)
    data = mujoco.MjData(robot.mj)
    data.qpos[:] = sim.qpos(0)
    mujoco.mj_kinematics(robot.mj, data)
    return _pose(data.site_xpos[robot.tcp_site_id], data.site_xmat[robot.tcp_site_id])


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
        camera_link = robot.mj.body(robot.mj.cam_bodyid[robot.camera_id]).name
        shown = {b.name for b in _subtree(spec.body(camera_link))}
        for body in _subtree(spec.body(robot.spec.base_body)):  # the floating base's subtree is the robot
            if body.name not in shown:
                for geom in body.geoms:
                    geom.group = HIDDEN_GROUP
        self.mj = spec.compile()
        self.data = mujoco.MjData(self.mj)
        self.data.qpos[:] = robot.home_qpos
        mujoco.mj_kinematics(self.mj, self.data)
        # The home pose: the TCP and the base in the world; the robot is then moved as one rigid body.
        d, base = self.data, robot.base_body_id
        tcp_home = _pose(d.site_xpos[robot.tcp_site_id], d.site_xmat[robot.tcp_site_id])
        self._tcp_to_base = np.linalg.inv(tcp_home) @ _pose(d.xpos[base], d.xmat[base])
        self.stand_tcp = standing_tcp_in_world(robot)
        vis = self.mj.vis.global_
        if image_px > min(vis.offwidth, vis.offheight):
            raise ValueError(f"image size {image_px} px exceeds the scene's offscreen buffer "
                             f"{vis.offwidth}x{vis.offheight}")
        self.renderer = mujoco.Renderer(self.mj, image_px, image_px)
        prop = self.mj.body(PROP_BODY)
        self._prop_mocap, self._prop_geom = int(prop.mocapid[0]), int(prop.geomadr[0])
        self._prop_hidden = self.data.mocap_pos[self._prop_mocap].copy()

    def place_prop(self, size_m: float | None) -> None:
        """The prop this size for the next frames (render's ``prop`` poses it), or out of sight (None)."""
        if size_m is not None:
            self.mj.geom_size[self._prop_geom] = size_m / 2
        else:
            self.data.mocap_pos[self._prop_mocap] = self._prop_hidden

    def render(self, tcp_in_world: np.ndarray, prop: Prop | None = None) -> np.ndarray:
        import mujoco

        if prop is not None:
            self.data.mocap_pos[self._prop_mocap], self.data.mocap_quat[self._prop_mocap] = prop.pos_m, prop.quat_wxyz
        base = tcp_in_world @ self._tcp_to_base
        # The free joint (qpos[:FREE_QPOS], umi_sim.model): position, then orientation (w, x, y, z).
        self.data.qpos[:3] = base[:3, 3]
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


def _in_world(stand_tcp: np.ndarray, time_s, pos_m, quat_wxyz, width_m, t: np.ndarray):
    """The motion at times ``t`` played from the standing robot's TCP (4x4 world poses), with its gripper widths:
    as the replay policy plays it in the loop from the current TCP (umi_traj.trajset.Anchor: its displacements
    and rotations in the task frame), so the demonstrations begin with the view the robot has there and move as
    the generated motion does."""
    s = resample(time_s, pos_m, quat_wxyz, width_m, t)
    anchor = Anchor.at(stand_tcp[:3, 3], quat_from_matrix(stand_tcp[:3, :3]), pos_m[0], quat_wxyz[0])
    return pose_from_quat(*anchor.apply(s.pos_m, s.quat_wxyz)), s.gripper_width_m


def prop_place(stand_tcp: np.ndarray, time_s, pos_m, quat_wxyz, width_m, info: dict) -> dict | None:
    """Where a demonstration's object rests (its centre at the TCP's grasp pose, in the world) and its size, for
    a motion that grasps one (``grasp_s`` event, ``object_width_m``) before it ends (--duration may cut it);
    None for the others."""
    grasp_s, size_m = info.get("events_s", {}).get("grasp_s"), info.get("params", {}).get("object_width_m")
    if grasp_s is None or size_m is None or grasp_s > time_s[-1]:
        return None
    pose, _ = _in_world(stand_tcp, time_s, pos_m, quat_wxyz, width_m, np.array([grasp_s]))
    return {"position_m": pose[0, :3, 3].tolist(), "quat_wxyz": quat_from_matrix(pose[0, :3, :3]).tolist(),
            "size_m": float(size_m)}


def _episode(job: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, dict | None]) -> dict:
    """One demonstration: the motion resampled at ``fps``, rendered (with its object, if it has one) and
    JPEG-XL-encoded (in the worker: encoding is the slow part), with UMI's low-dim keys."""
    time_s, pos_m, quat_wxyz, width_m, fps, place = job
    t = np.arange(int(np.floor(time_s[-1] * fps)) + 1) / fps
    r = _worker_renderer
    poses, widths = _in_world(r.stand_tcp, time_s, pos_m, quat_wxyz, width_m, t)
    prop = None if place is None else Prop(place["position_m"], place["quat_wxyz"], size_m=place["size_m"])
    r.place_prop(None if prop is None else prop.size_m)
    images = []
    for ti, pose, w in zip(t, poses, widths, strict=True):
        if prop is not None:
            prop.update(float(ti), pose[:3, 3], quat_from_matrix(pose[:3, :3]), float(w))
        images.append(r.render(pose, prop))
    frames = encode_frames(np.stack(images))
    pos = poses[:, :3, 3]
    rotvec = quat_to_rotvec(quat_from_matrix(poses[:, :3, :3]))
    start = np.concatenate((pos[0], rotvec[0]))
    end = np.concatenate((pos[-1], rotvec[-1]))
    n = len(t)
    return {"robot0_eef_pos": pos, "robot0_eef_rot_axis_angle": rotvec,
            "robot0_gripper_width": widths[:, None],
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
    stand_tcp = standing_tcp_in_world(RobotModel())
    motions = [(tr.time_s, tr.pos_m, tr.quat_wxyz, tr.gripper_width_m) for tr in (ts[k] for k in range(len(ts)))]
    places = [prop_place(stand_tcp, *m, info) for m, info in zip(motions, ts.meta["trajectories"], strict=True)]
    jobs = [(*m, fps, place) for m, place in zip(motions, places, strict=True)]
    # Which trajectories were demonstrated: their generator's version decides what a policy trained on them saw.
    made_by = {"umi_on_legs": {"trajectories": ts.meta["source"], "generator": {
        k: ts.meta["generator"][k] for k in ("name", "version")}, "image_px": image_px, "fps": fps,
        "placement": "task_frame", "props": places}}
    with ReplayBufferWriter(out, attrs=made_by) as writer, _rendered(jobs, image_px, workers) as episodes:
        for done, ep in enumerate(episodes, 1):
            writer.append(ep)
            if progress is not None:
                progress(done, len(jobs))
    return Path(out)
