"""umi_traj's trajectory-set file: round trip, every validation error, interpolation, the packed torch layout."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from umi_traj.rotations import (
    make_sign_continuous,
    quat_angle,
    quat_from_axis_angle,
    quat_from_rotvec,
    quat_mul,
    quat_slerp,
    quat_to_matrix,
    quat_to_rotvec,
)
from umi_traj.trajset import FORMAT_NAME, FORMAT_VERSION, TrajectoryFormatError, TrajectorySet, default_meta

Z = np.array([0.0, 0.0, 1.0])


def small_set() -> TrajectorySet:
    """Two trajectories: 4 samples at 200 Hz turning about z (0, 90, 90, 180 deg); 3 samples at uneven times
    turning about x."""
    t0 = np.arange(4) / 200.0
    p0 = np.array([[0.0, 0.0, 0.4], [0.01, 0.0, 0.4], [0.03, 0.02, 0.42], [0.03, 0.02, 0.5]])
    q0 = quat_from_axis_angle(Z, np.array([0.0, math.pi / 2, math.pi / 2, math.pi]))
    w0 = np.array([0.08, 0.06, 0.04, 0.04])
    t1 = np.array([0.0, 0.1, 0.3])
    p1 = np.array([[0.0, 0.0, 0.3], [0.1, 0.0, 0.3], [0.1, 0.2, 0.3]])
    q1 = quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.2, 0.4]))
    w1 = np.array([0.0, 0.01, 0.02])
    meta = default_meta("test", "tests/test_traj_format.py", trajectories=[{"kind": "a"}, {"kind": "b"}])
    return TrajectorySet.from_trajectories([(t0, p0, q0, w0), (t1, p1, q1, w1)], meta)


def write_npz(path, ts: TrajectorySet, **override) -> None:
    arrays = {
        "time_s": ts.time_s, "pos_m": ts.pos_m, "quat_wxyz": ts.quat_wxyz, "gripper_width_m": ts.gripper_width_m,
        "starts": ts.starts, "meta_json": np.array(json.dumps(ts.meta)),
    }
    arrays.update(override)
    arrays = {k: v for k, v in arrays.items() if v is not None}
    with open(path, "wb") as f:
        np.savez(f, **arrays)


# -- round trip ---------------------------------------------------------------------------------------------------
def test_round_trip_is_bit_exact(tmp_path):
    ts = small_set()
    path = ts.save(tmp_path / "set.npz")
    back = TrajectorySet.load(path)
    for f in ("time_s", "pos_m", "quat_wxyz", "gripper_width_m", "starts"):
        a, b = getattr(ts, f), getattr(back, f)
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    assert back.meta == ts.meta
    assert back.meta["format"] == FORMAT_NAME and back.meta["version"] == FORMAT_VERSION
    assert back.time_s.dtype == np.float64 and back.starts.dtype == np.int64
    # meta_json is a 0-d unicode array and nothing in the file needs pickle.
    with np.load(path, allow_pickle=False) as npz:
        assert npz["meta_json"].shape == () and npz["meta_json"].dtype.kind == "U"


def test_iteration_and_views():
    ts = small_set()
    trs = list(ts)
    assert [len(t) for t in trs] == [4, 3] and len(ts) == 2
    assert trs[1].info["kind"] == "b" and trs[1].duration_s == pytest.approx(0.3)
    np.testing.assert_array_equal(trs[1].pos_m, ts.pos_m[4:7])
    np.testing.assert_allclose(ts.durations_s, [0.015, 0.3])
    with pytest.raises(IndexError):
        ts[2]


def test_concatenate_keeps_kinds():
    a = small_set()
    both = TrajectorySet.concatenate([a, a])
    assert len(both) == 4 and list(both.lengths) == [4, 3, 4, 3]
    assert [both.info(k)["kind"] for k in range(4)] == ["a", "b", "a", "b"]
    both.validate()


# -- validation: one sentence naming the file and the problem ------------------------------------------------------
def _error(path) -> str:
    with pytest.raises(TrajectoryFormatError) as exc:
        TrajectorySet.load(path)
    msg = str(exc.value)
    assert str(path) in msg and "\n" not in msg, msg
    return msg


def _case(tmp_path, name, **override) -> str:
    path = tmp_path / f"{name}.npz"
    write_npz(path, small_set(), **override)
    return _error(path)


def test_error_missing_file_and_not_an_archive(tmp_path):
    assert "no such file" in _error(tmp_path / "absent.npz")
    bad = tmp_path / "garbage.npz"
    bad.write_bytes(b"this is not a zip archive")
    assert "cannot be read as a .npz archive" in _error(bad)


def test_error_missing_field(tmp_path):
    assert "lacks starts" in _case(tmp_path, "nostarts", starts=None)


def test_error_pickled_array(tmp_path):
    assert "pickled (object) array" in _case(tmp_path, "obj", pos_m=np.array([{"a": 1}], dtype=object))


def test_error_wrong_shape(tmp_path):
    ts = small_set()
    msg = _case(tmp_path, "shape", pos_m=ts.pos_m[:, :2])
    assert "pos_m has shape (7, 2), expected (N, 3) with N = 7" in msg
    msg = _case(tmp_path, "rows", quat_wxyz=ts.quat_wxyz[:5])
    assert "quat_wxyz has shape (5, 4)" in msg


def test_error_dtypes(tmp_path):
    ts = small_set()
    assert "time_s must be float64" in _case(tmp_path, "t32", time_s=ts.time_s.astype(np.float32))
    assert "starts must be integer" in _case(tmp_path, "sf", starts=ts.starts.astype(np.float64))


def test_error_nan(tmp_path):
    pos = small_set().pos_m.copy()
    pos[5, 1] = np.nan
    msg = _case(tmp_path, "nan", pos_m=pos)
    assert "pos_m has a non-finite value (NaN or inf) at row 5 (trajectory 1, t = 0.100 s)" in msg


def test_error_non_unit_quaternion(tmp_path):
    q = small_set().quat_wxyz.copy()
    q[2] *= 0.5
    msg = _case(tmp_path, "norm", quat_wxyz=q)
    assert "quat_wxyz at row 2 (trajectory 0" in msg and "has norm 0.500000, not 1" in msg


def test_error_sign_flip(tmp_path):
    q = small_set().quat_wxyz.copy()
    q[5:] *= -1.0  # rows 4 and 5 are trajectory 1's first two samples
    msg = _case(tmp_path, "flip", quat_wxyz=q)
    assert "flips sign at row 5 (trajectory 1" in msg and "sign-continuous" in msg


def test_error_non_monotonic_time(tmp_path):
    t = small_set().time_s.copy()
    t[2] = t[1]
    msg = _case(tmp_path, "mono", time_s=t)
    assert "time_s is not strictly increasing at row 2 (trajectory 0" in msg


def test_error_time_not_from_zero(tmp_path):
    t = small_set().time_s.copy()
    t[4:] += 0.5
    assert "trajectory 1 starts at t = 0.5 s, not 0" in _case(tmp_path, "t0", time_s=t)


def test_error_starts(tmp_path):
    msg = _case(tmp_path, "starts", starts=np.array([0, 4, 4, 7]))
    assert "starts must begin at 0, end at N = 7 and increase strictly" in msg
    assert "end at N = 7" in _case(tmp_path, "starts2", starts=np.array([0, 4, 6]))


def test_error_start_xy(tmp_path):
    pos = small_set().pos_m.copy()
    pos[4:, 0] += 0.25
    msg = _case(tmp_path, "xy", pos_m=pos)
    assert "trajectory 1 starts at xy (0.2500, 0.0000) m, not (0, 0)" in msg


def test_error_negative_gripper(tmp_path):
    w = small_set().gripper_width_m.copy()
    w[3] = -0.01
    assert "gripper_width_m is negative" in _case(tmp_path, "grip", gripper_width_m=w)


def test_error_meta(tmp_path):
    ts = small_set()
    assert "meta_json is not valid JSON" in _case(tmp_path, "json", meta_json=np.array("{not json"))
    assert "0-d unicode array" in _case(tmp_path, "jb", meta_json=np.array([1, 2]))
    for key, value, expect in (
        ("version", 2, "unknown format version 2 (this reader knows version 1; update umi_traj)"),
        ("version", "1", "unknown format version '1'"),
        ("format", "something.else", "meta format is 'something.else'"),
        ("sample_rate_hz", -5, "sample_rate_hz must be a positive number"),
        ("trajectories", [{}], "meta 'trajectories' must be a list of 2 entries"),
    ):
        meta = dict(ts.meta, **{key: value})
        assert expect in _case(tmp_path, f"meta_{key}", meta_json=np.array(json.dumps(meta))), key
    meta = {k: v for k, v in ts.meta.items() if k != "frame"}
    assert "meta_json lacks frame" in _case(tmp_path, "meta_frame", meta_json=np.array(json.dumps(meta)))


def test_save_refuses_an_invalid_set(tmp_path):
    ts = small_set()
    ts.pos_m[0, 0] = 0.5
    with pytest.raises(TrajectoryFormatError, match="starts at xy"):
        ts.save(tmp_path / "x.npz")


# -- rotations -----------------------------------------------------------------------------------------------------
def test_rotvec_round_trip_and_sign_continuity():
    rng = np.random.default_rng(0)
    rv = rng.normal(size=(50, 3))
    rv *= (rng.uniform(0, math.pi, size=50) / np.linalg.norm(rv, axis=1))[:, None]
    q = quat_from_rotvec(rv)
    np.testing.assert_allclose(quat_to_rotvec(q), rv, atol=1e-12)
    np.testing.assert_allclose(quat_from_rotvec(np.zeros(3)), [1, 0, 0, 0])
    signs = np.where(rng.uniform(size=50) < 0.5, -1.0, 1.0)[:, None]
    flipped = make_sign_continuous(q * signs, np.array([0, 20, 50]))
    assert np.all(np.sum(flipped[1:20] * flipped[:19], axis=1) >= 0)
    np.testing.assert_array_equal(flipped[[0, 20]], (q * signs)[[0, 20]])  # each keeps its first sign


def test_quat_angle_is_accurate_for_small_rotations():
    q0 = quat_from_axis_angle(Z, 0.3)
    q1 = quat_from_axis_angle(Z, 0.3 + 1e-4)
    assert quat_angle(q0.astype(np.float32), q1.astype(np.float32)) == pytest.approx(1e-4, rel=2e-2)
    assert quat_angle(q0, -q1) == pytest.approx(1e-4, rel=1e-6)


# -- interpolation --------------------------------------------------------------------------------------------------
def test_sample_at_knots_is_exact():
    ts = small_set()
    k = np.repeat([0, 1], [4, 3])
    s = ts.sample(k, ts.time_s)
    np.testing.assert_array_equal(s.pos_m, ts.pos_m.astype(np.float64))
    np.testing.assert_array_equal(s.quat_wxyz, ts.quat_wxyz.astype(np.float64))
    np.testing.assert_array_equal(s.gripper_width_m, ts.gripper_width_m.astype(np.float64))


def test_sample_midpoints_linear_and_slerp():
    ts = small_set()
    s = ts.sample(0, 0.0025)  # between samples 0 and 1: 0 -> 90 deg about z
    np.testing.assert_allclose(s.pos_m, [0.005, 0.0, 0.4], atol=1e-7)
    np.testing.assert_allclose(s.quat_wxyz, quat_from_axis_angle(Z, math.pi / 4), atol=1e-6)
    assert s.gripper_width_m == pytest.approx(0.07)
    s = ts.sample(0, 0.01375)  # 90 -> 180 deg, three quarters of the way
    np.testing.assert_allclose(quat_to_matrix(s.quat_wxyz), quat_to_matrix(quat_from_axis_angle(Z, 0.875 * math.pi)),
                               atol=1e-6)
    s = ts.sample(1, 0.2)  # uneven times: half-way between t 0.1 and 0.3
    np.testing.assert_allclose(s.pos_m, [0.1, 0.1, 0.3], atol=1e-7)
    assert float(quat_angle(s.quat_wxyz, quat_from_axis_angle(np.array([1.0, 0, 0]), 0.3))) < 1e-6


def test_slerp_path_is_geodesic():
    q0 = quat_from_axis_angle(np.array([1.0, 2.0, 3.0]), 0.4)
    q1 = quat_mul(q0, quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), 1.2))
    alpha = np.linspace(0, 1, 11)
    q = quat_slerp(q0, -q1, alpha)  # the other sign of q1: still the short way
    np.testing.assert_allclose(quat_angle(q0, q), 1.2 * alpha, atol=1e-12)
    np.testing.assert_array_equal(q[0], q0)


def test_sample_clamps_at_the_ends():
    ts = small_set()
    s = ts.sample([0, 0, 1, 1], [-1.0, 5.0, -0.1, 0.31])
    np.testing.assert_array_equal(s.pos_m[0], ts.pos_m[0].astype(np.float64))
    np.testing.assert_array_equal(s.pos_m[1], ts.pos_m[3].astype(np.float64))
    np.testing.assert_array_equal(s.pos_m[2], ts.pos_m[4].astype(np.float64))
    np.testing.assert_array_equal(s.pos_m[3], ts.pos_m[6].astype(np.float64))
    with pytest.raises(IndexError):
        ts.sample(2, 0.0)


def test_sample_is_vectorised():
    ts = small_set()
    k = np.array([[0], [1], [0]])
    t = np.linspace(0.0, 0.3, 5)[None, :]
    s = ts.sample(k, t)
    assert s.pos_m.shape == (3, 5, 3) and s.quat_wxyz.shape == (3, 5, 4) and s.gripper_width_m.shape == (3, 5)
    for i in range(3):
        for j in range(5):
            one = ts.sample(int(k[i, 0]), float(t[0, j]))
            np.testing.assert_allclose(s.pos_m[i, j], one.pos_m, atol=1e-12)
            np.testing.assert_allclose(s.quat_wxyz[i, j], one.quat_wxyz, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(s.quat_wxyz, axis=-1), 1.0, atol=1e-6)


# -- packed torch layout --------------------------------------------------------------------------------------------
def test_pack_torch_layout_and_lookup():
    torch = pytest.importorskip("torch")
    from umi_traj.generators import generate

    ts = TrajectorySet.concatenate([generate("pick", 2, seed=1), generate("toss", 1, seed=1)])
    packed = ts.pack_torch("cpu")
    K, T = len(ts), int(ts.lengths.max())
    assert packed.pos_m.shape == (K, T, 3) and packed.quat_wxyz.shape == (K, T, 4)
    assert packed.gripper_width_m.shape == (K, T) and packed.lengths.tolist() == ts.lengths.tolist()
    assert packed.pos_m.dtype == torch.float32 and packed.lengths.dtype == torch.int64
    assert packed.rate_hz == 200.0 and packed.dt_s == pytest.approx(0.005)
    for k, tr in enumerate(ts):
        n = len(tr)
        np.testing.assert_allclose(packed.pos_m[k, :n].numpy(), tr.pos_m, atol=1e-7)
        np.testing.assert_allclose(packed.quat_wxyz[k, :n].numpy(), tr.quat_wxyz, atol=1e-6)
        # Padding repeats the last valid sample.
        assert torch.equal(packed.pos_m[k, n:], packed.pos_m[k, n - 1].expand(T - n, 3))
    # Lookup by (env, preview times): grid times return samples; past the end holds the last pose.
    env_traj = torch.tensor([0, 2, 1, 2])
    times = torch.tensor([0.0, 0.02, 0.04, 1.0])[None, :] + torch.tensor([0.5, 1.0, 2.0, 100.0])[:, None]
    pos, quat, width = packed.lookup(env_traj, times)
    assert pos.shape == (4, 4, 3) and quat.shape == (4, 4, 4) and width.shape == (4, 4)
    ref = ts.sample(env_traj.numpy()[:, None], times.double().numpy())
    np.testing.assert_allclose(pos.numpy(), ref.pos_m, atol=1e-5)
    np.testing.assert_allclose(np.abs(np.sum(quat.numpy() * ref.quat_wxyz, axis=-1)), 1.0, atol=1e-5)
    np.testing.assert_allclose(width.numpy(), ref.gripper_width_m, atol=1e-6)
    np.testing.assert_allclose(pos[3].numpy(), np.repeat(ts[2].pos_m[-1:], 4, axis=0), atol=1e-7)
    # The same times as grid indices (what the training env asks for): the same samples, without interpolating;
    # before the start and past the end they clamp as lookup does.
    pos_i, quat_i, width_i = packed.lookup_index(env_traj, (times * 200.0).round().long())
    for a, b in ((pos_i, pos), (quat_i, quat), (width_i, width)):  # lookup's a is 0 to float rounding
        np.testing.assert_allclose(a.numpy(), b.numpy(), atol=1e-6)
    first_last, _, _ = packed.lookup_index(torch.tensor([1, 1]), torch.tensor([-12, 10**6]))
    expected = torch.stack((packed.pos_m[1, 0], packed.pos_m[1, packed.lengths[1] - 1]))
    assert torch.equal(first_last, expected)
    # Between grid samples: interpolated like TrajectorySet.sample; one time per env also works.
    pos1, _, _ = packed.lookup(torch.tensor([0, 1]), torch.tensor([1.0025, 0.3337]))
    ref1 = ts.sample([0, 1], [1.0025, 0.3337])
    np.testing.assert_allclose(pos1.numpy(), ref1.pos_m, atol=1e-5)


def test_pack_torch_resamples_uneven_times():
    pytest.importorskip("torch")
    ts = small_set()
    packed = ts.pack_torch(rate_hz=20.0)  # trajectory 1 (0, 0.1, 0.3 s) onto a 50 ms grid: 7 samples
    assert packed.lengths.tolist() == [1, 7]
    np.testing.assert_allclose(packed.pos_m[1, 3].numpy(), [0.1, 0.05, 0.3], atol=1e-6)
