"""tools/device/wbc_job.py --detach / wait: a job that outlives the call that started it (docs/wbc.md)."""

from __future__ import annotations

import os
import subprocess
import sys

from helpers import REPO_ROOT

JOB = REPO_ROOT / "tools" / "device" / "wbc_job.py"


def _job(tmp_path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "WBC_JOB_WORK": str(tmp_path / "work"), "WBC_JOB_DETACHED": str(tmp_path / "detached"),
           "OUT": str(tmp_path / "out"), "WARP_CACHE_PATH": str(tmp_path / "warpcache")}
    return subprocess.run([sys.executable, str(JOB), *args], env=env, capture_output=True, text=True, timeout=120)


def test_a_detached_job_runs_on_after_its_starter_returns_and_wait_collects_its_output(tmp_path):
    started = _job(tmp_path, "--detach", "--wait-s", "0", "data", "--traj-count", "4", "--episodes", "2")
    assert started.returncode == 75, started.stdout + started.stderr  # returned at once: still running
    assert not (tmp_path / "out").exists()  # the detached job writes to its own folder, not this call's $OUT
    done = _job(tmp_path, "wait", "--timeout-s", "100")
    assert done.returncode == 0, done.stdout + done.stderr
    assert "ended, exit code 0" in done.stdout
    assert {"job.log", "exit_code"} <= {p.name for p in (tmp_path / "out").iterdir()}
    assert "generated toss_4_s0.npz" in (tmp_path / "out" / "job.log").read_text()
    assert (tmp_path / "work" / "toss_2_s1.npz").exists()


def test_a_detached_job_that_fails_says_so_to_wait(tmp_path):
    # --resume of a run that has no checkpoint: the job ends with its message; wait reports its exit code.
    _job(tmp_path, "--detach", "main", "--name", "none", "--resume", "--no-bench", "--device", "cpu",
         "--traj-count", "2", "--episodes", "1")
    done = _job(tmp_path, "wait", "--timeout-s", "100")
    assert done.returncode == 1, done.stdout + done.stderr
    assert "holds no checkpoint" in (tmp_path / "out" / "job.log").read_text()


def test_wait_without_a_detached_job_says_what_to_do(tmp_path):
    out = _job(tmp_path, "wait", "--timeout-s", "1")
    assert out.returncode != 0 and "start one with wbc_job.py --detach" in out.stderr


def test_detached_jobs_side_by_side_are_waited_for_together_and_come_back_one_tar_each(tmp_path):
    import tarfile

    for tag, count in (("a", "4"), ("b", "6")):
        started = _job(tmp_path, "--detach", "--tag", tag, "data", "--traj-count", count, "--episodes", "2")
        assert "as " + tag in started.stdout, started.stdout + started.stderr
    one = _job(tmp_path, "wait", "--tag", "b", "--timeout-s", "100")  # one of them: its files as they are
    assert one.returncode == 0 and "generated toss_6_s0.npz" in (tmp_path / "out" / "job.log").read_text()
    both = _job(tmp_path, "wait", "--timeout-s", "100")  # every detached job: a tar each (8 files a call at most)
    assert both.returncode == 0, both.stdout + both.stderr
    for tag, count in (("a", "4"), ("b", "6")):
        with tarfile.open(tmp_path / "out" / f"{tag}.tar") as tar:
            assert {f"{tag}/job.log", f"{tag}/exit_code"} <= set(tar.getnames())
            assert f"generated toss_{count}_s0.npz" in tar.extractfile(f"{tag}/job.log").read().decode()
    missing = _job(tmp_path, "wait", "--tag", "c", "--timeout-s", "1")
    assert missing.returncode != 0 and "no detached job c" in missing.stderr
