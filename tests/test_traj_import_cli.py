"""umi_traj importers (on files this test writes itself in the official layouts) and the `umi traj` CLI."""

from __future__ import annotations

import json
import math
import os
import pickle

import numpy as np
import pytest
from helpers import umi_cli

from umi_traj.importers import (
    UMI_FPS,
    TrajectoryImportError,
    import_umi_on_legs_pickle,
    import_umi_zarr,
)
from umi_traj.rotations import quat_from_rotvec, quat_to_matrix
from umi_traj.trajset import TrajectorySet

RZ_MINUS_90 = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # x' = y, y' = -x


# -- official UMI-on-Legs pickle ---------------------------------------------------------------------------------------
def write_official_pickle(path) -> list[dict]:
    rng = np.random.default_rng(0)
    n = 300
    t = np.arange(n) / 200.0
    episodes = []
    for k in range(3):
        pos = np.stack((0.2 * t, 0.05 * np.sin(t), 0.4 + 0.1 * t), axis=1) + [0.01 * k, 0.0, 0.0]
        rotvec = np.stack((0.3 * t, -0.2 * t, 0.1 + 0.0 * t), axis=1) + rng.normal(size=3) * 0.1
        ep = {"ee_pos": pos, "ee_axis_angle": rotvec.astype(np.float32), "t": np.linspace(0, n / 200, n + 1)}
        if k == 0:
            ep["gripper_width"] = np.linspace(0.08, 0.02, n)
        elif k == 1:
            ep["gripper_width"] = np.zeros_like(pos)  # the official random/pushing generators' (T, 3) zeros
        episodes.append(ep)
    with open(path, "wb") as f:
        pickle.dump(episodes, f)
    return episodes


def test_official_pickle_import(tmp_path):
    src = tmp_path / "tossing_raw.pkl"
    episodes = write_official_pickle(src)
    ts = import_umi_on_legs_pickle(src)
    assert len(ts) == 3 and ts.sample_rate_hz == 200.0 and ts.meta["importer"]["format"] == "umi-on-legs"
    for k, tr in enumerate(ts):
        ep = episodes[k]
        np.testing.assert_allclose(tr.time_s, np.arange(300) / 200.0)
        expect = ep["ee_pos"] - [ep["ee_pos"][0, 0], ep["ee_pos"][0, 1], 0.0]  # start xy moved to 0, z kept
        np.testing.assert_allclose(tr.pos_m, expect, atol=1e-6)
        np.testing.assert_allclose(quat_to_matrix(tr.quat_wxyz), quat_to_matrix(quat_from_rotvec(ep["ee_axis_angle"])),
                                   atol=1e-6)
    np.testing.assert_allclose(ts[0].gripper_width_m, episodes[0]["gripper_width"], atol=1e-7)
    assert np.all(ts[1].gripper_width_m == 0.0) and np.all(ts[2].gripper_width_m == 0.0)


def test_official_pickle_refuses_code(tmp_path):
    marker = tmp_path / "pwned"

    class Exploit:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    src = tmp_path / "evil.pkl"
    src.write_bytes(pickle.dumps([{"ee_pos": Exploit()}]))
    with pytest.raises(TrajectoryImportError, match=r"refused to load (posix|os)\.system") as exc:
        import_umi_on_legs_pickle(src)
    assert str(src) in str(exc.value) and "\n" not in str(exc.value)
    assert not marker.exists()


def test_official_pickle_layout_errors(tmp_path):
    src = tmp_path / "bad.pkl"
    src.write_bytes(pickle.dumps([{"ee_pos": np.zeros((4, 3)), "ee_axis_angle": np.zeros((5, 3))}]))
    with pytest.raises(TrajectoryImportError, match="entry 0 has ee_pos"):
        import_umi_on_legs_pickle(src)
    src.write_bytes(pickle.dumps({"ee_pos": 1}))
    with pytest.raises(TrajectoryImportError, match="expected a non-empty list of dicts"):
        import_umi_on_legs_pickle(src)


# -- UMI dataset.zarr.zip ---------------------------------------------------------------------------------------------
def write_umi_zarr(path, image_px: int = 16) -> dict:
    """A UMI replay buffer as UMI writes it (zarr v2 ZipStore): two episodes, 59.94 fps, JPEG-XL images."""
    import zarr
    from imagecodecs.numcodecs import Jpegxl, register_codecs

    register_codecs()
    n0, n1 = 120, 75
    t0, t1 = np.arange(n0) / UMI_FPS, np.arange(n1) / UMI_FPS
    # Episode 0: the demonstrator moves forward (+y of the tag frame) at 0.3 m/s, 5 cm above the tag plane.
    pos0 = np.stack((0.2 + 0.0 * t0, -0.1 + 0.3 * t0, 0.05 + 0.0 * t0), axis=1)
    rot0 = np.repeat([[0.1, 0.2, 0.3]], n0, axis=0)
    # Episode 1: turning about the tag's z at 1 rad/s, moving up.
    pos1 = np.stack((0.5 + 0.0 * t1, 0.3 + 0.0 * t1, 0.2 + 0.1 * t1), axis=1)
    rot1 = np.stack((0.0 * t1, 0.0 * t1, 0.5 + 1.0 * t1), axis=1)
    width = np.concatenate((np.linspace(0.08, 0.03, n0), np.full(n1, 0.05)))[:, None]
    total = n0 + n1
    store = zarr.ZipStore(str(path), mode="w")
    root = zarr.group(store=store)
    data, meta = root.create_group("data"), root.create_group("meta")
    meta.array("episode_ends", np.array([n0, total], dtype=np.int64), compressor=None)
    data.array("robot0_eef_pos", np.concatenate((pos0, pos1)).astype(np.float32), chunks=(total, 3), compressor=None)
    data.array("robot0_eef_rot_axis_angle", np.concatenate((rot0, rot1)).astype(np.float32), chunks=(total, 3),
               compressor=None)
    data.array("robot0_gripper_width", width.astype(np.float32), chunks=(total, 1), compressor=None)
    for key in ("robot0_demo_start_pose", "robot0_demo_end_pose"):
        data.array(key, np.zeros((total, 6), np.float32), chunks=(total, 6), compressor=None)
    rgb = np.random.default_rng(0).integers(0, 255, size=(total, image_px, image_px, 3), dtype=np.uint8)
    data.array("camera0_rgb", rgb, chunks=(1, image_px, image_px, 3), compressor=Jpegxl(level=99))
    store.close()
    return {"n": (n0, n1), "pos": (pos0, pos1), "rot": (rot0, rot1), "width": width[:, 0]}


def check_umi_import(ts: TrajectorySet, src: dict) -> None:
    assert len(ts) == 2 and ts.sample_rate_hz == 200.0
    for k in range(2):
        tr = ts[k]
        n = src["n"][k]
        # 59.94 fps -> 200 Hz over the same span.
        expect_len = math.floor((n - 1) / UMI_FPS * 200.0 + 1e-6) + 1
        assert len(tr) == expect_len
        np.testing.assert_allclose(tr.time_s, np.arange(expect_len) / 200.0)
        assert tr.pos_m[0, 0] == 0.0 and tr.pos_m[0, 1] == 0.0  # start xy at 0
        np.testing.assert_allclose(tr.pos_m[0, 2], src["pos"][k][0, 2], atol=1e-6)  # z kept
        # Orientation: R_task = Rz(-90 deg) R_table (the TCP frame itself unchanged).
        r_table = quat_to_matrix(quat_from_rotvec(src["rot"][k][0]))
        np.testing.assert_allclose(quat_to_matrix(tr.quat_wxyz[0]), RZ_MINUS_90 @ r_table, atol=1e-6)
    # Episode 0: forward along the tag's +y becomes forward along the task's +x, at 0.3 m/s, linearly resampled.
    tr = ts[0]
    np.testing.assert_allclose(tr.pos_m[:, 0], 0.3 * tr.time_s, atol=2e-6)
    np.testing.assert_allclose(tr.pos_m[:, 1], 0.0, atol=2e-6)
    np.testing.assert_allclose(tr.gripper_width_m, np.interp(tr.time_s, np.arange(120) / UMI_FPS, src["width"][:120]),
                               atol=1e-6)
    # Episode 1: the yaw rate survives resampling (slerp), rotated frames still 1 rad/s about z.
    tr = ts[1]
    r = quat_to_matrix(tr.quat_wxyz)
    yaw = np.unwrap(np.arctan2(r[:, 1, 0], r[:, 0, 0]))
    np.testing.assert_allclose(np.diff(yaw) * 200.0, 1.0, atol=1e-3)
    assert yaw[0] == pytest.approx(0.5 - math.pi / 2, abs=1e-5)
    np.testing.assert_allclose(tr.pos_m[:, 2], 0.2 + 0.1 * tr.time_s, atol=2e-6)


def test_umi_zarr_import_in_process(tmp_path):
    path = tmp_path / "dataset.zarr.zip"
    src = write_umi_zarr(path)
    check_umi_import(import_umi_zarr(path), src)
    with pytest.raises(TrajectoryImportError, match=r"no data/robot1_eef_pos \(gripper 1\)"):
        import_umi_zarr(path, gripper=1)


def test_umi_zarr_errors(tmp_path):
    import zipfile

    empty = tmp_path / "empty.zarr.zip"
    with zipfile.ZipFile(empty, "w") as z:
        z.writestr("readme.txt", "no zarr here")
    with pytest.raises(TrajectoryImportError) as exc:
        import_umi_zarr(empty)
    assert str(empty) in str(exc.value) and "\n" not in str(exc.value)


# -- CLI ---------------------------------------------------------------------------------------------------------------
def _one_sentence_error(proc) -> str:
    assert proc.returncode != 0
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error:")]
    assert len(errors) == 1 and all(ln.startswith(("error:", "warning:")) for ln in lines), proc.stderr
    return errors[0]


def test_cli_generate_show_stats(tmp_path):
    out = tmp_path / "toss.npz"
    proc = umi_cli("traj", "generate", "--kind", "toss", "--count", "3", "--seed", "4", "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    assert out.exists() and "wrote 3 toss trajectories" in proc.stdout
    png = tmp_path / "plot.png"
    proc = umi_cli("traj", "show", str(out), "-k", "1", "-o", str(png))
    assert proc.returncode == 0, proc.stderr
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "toss" in proc.stdout and "#1" in proc.stdout
    proc = umi_cli("traj", "stats", str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    stats = json.loads(proc.stdout)
    assert stats["count"] == 3 and stats["sample_rate_hz"] == 200.0
    toss = stats["kinds"]["toss"]
    for key in ("count", "duration_s", "peak_speed_mps", "mean_speed_mps", "peak_angular_speed_radps",
                "release_speed_mps", "pos_min_m", "pos_max_m"):
        assert key in toss, key
    assert 2.0 <= toss["release_speed_mps"]["min"] and toss["peak_speed_mps"]["max"] <= 3.0
    assert toss["release_speed_mps"] == toss["peak_speed_mps"]


def test_cli_import_umi_zarr_registers_the_codecs_itself(tmp_path):
    # A fresh process that never saw the test's codec registration: the importer must register JPEG-XL itself.
    path = tmp_path / "dataset.zarr.zip"
    src = write_umi_zarr(path)
    out = tmp_path / "umi.npz"
    proc = umi_cli("traj", "import", str(path), "-o", str(out), "--kind", "cup")
    assert proc.returncode == 0, proc.stderr
    ts = TrajectorySet.load(out)
    assert ts.kind == "cup" and ts.meta["importer"]["format"] == "umi-zarr"
    check_umi_import(ts, src)


def test_cli_import_pickle_warns(tmp_path):
    src = tmp_path / "official.pkl"
    write_official_pickle(src)
    out = tmp_path / "official.npz"
    proc = umi_cli("traj", "import", str(src), "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "unpickling can execute code" in proc.stderr and len(TrajectorySet.load(out)) == 3


def test_cli_malformed_inputs_give_one_sentence(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a trajectory set")
    line = _one_sentence_error(umi_cli("traj", "stats", str(bad)))
    assert "bad.npz" in line and "cannot be read as a .npz archive" in line
    line = _one_sentence_error(umi_cli("traj", "generate", "--kind", "wave", "-o", str(tmp_path / "w.npz")))
    assert "unknown trajectory kind 'wave'" in line
    line = _one_sentence_error(umi_cli("traj", "generate", "--kind", "toss", "--generator-version", "1", "-o",
                                       str(tmp_path / "v1.npz")))
    assert "generator version 1 cannot be made again" in line
    evil = tmp_path / "evil.pkl"
    evil.write_bytes(pickle.dumps([{"ee_pos": os.system}]))
    line = _one_sentence_error(umi_cli("traj", "import", str(evil), "-o", str(tmp_path / "e.npz"), "--format",
                                       "umi-on-legs"))
    assert "refused to load" in line


def test_replay_buffer_writer_appends_episodes_one_at_a_time(tmp_path):
    from umi_traj.replay_buffer import (
        ReplayBufferError,
        ReplayBufferWriter,
        encode_frames,
        episode_bounds,
        open_replay_buffer,
    )

    rng = np.random.default_rng(0)
    eps = [{"robot0_eef_pos": rng.normal(size=(n, 3)), "camera0_rgb": rng.integers(0, 255, (n, 8, 8, 3), np.uint8)}
           for n in (5, 3, 4)]
    path = tmp_path / "d.zarr.zip"
    with ReplayBufferWriter(path, attrs={"made_by": {"version": 3}}) as w:
        w.append(eps[0])
        w.append({**eps[1], "camera0_rgb": encode_frames(eps[1]["camera0_rgb"])})  # encoded elsewhere
        w.append(eps[2])
        with pytest.raises(ReplayBufferError, match="episode 3 has keys"):
            w.append({"robot0_eef_pos": np.zeros((2, 3))})
    with open_replay_buffer(path) as root:
        assert episode_bounds(root, path) == [(0, 5), (5, 8), (8, 12)]
        assert root.attrs["made_by"] == {"version": 3}
        pos, rgb = root["data"]["robot0_eef_pos"][:], root["data"]["camera0_rgb"][:]
    assert np.allclose(pos, np.concatenate([e["robot0_eef_pos"] for e in eps]).astype(np.float32))
    # JPEG-XL at UMI's level is lossy but close; every frame is where it belongs.
    truth = np.concatenate([e["camera0_rgb"] for e in eps]).astype(np.float32)
    assert rgb.shape == (12, 8, 8, 3) and np.abs(rgb - truth).mean() < 8.0
    assert np.abs(rgb[7] - truth[7]).mean() < np.abs(rgb[7] - truth[6]).mean()
    # An error inside the block leaves neither a dataset nor the working directory.
    with pytest.raises(RuntimeError), ReplayBufferWriter(tmp_path / "e.zarr.zip") as w:
        w.append(eps[0])
        raise RuntimeError("producer failed")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.zarr.zip"]
