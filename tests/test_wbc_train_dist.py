"""Data-parallel WBC training without GPUs: `umi wbc train --gpus 2 --device cpu` runs two gloo ranks (torchrun's
launcher, real processes) whose weights must stay identical, with rank 0 alone writing, and resumes."""

from __future__ import annotations

import json

import pytest
import torch
from helpers import umi_cli

from umi_traj.generators import generate


@pytest.fixture(scope="module")
def toss_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("traj") / "toss.npz"
    generate("toss", count=3, seed=0).save(path)
    return path


def _train(toss_file, out, *extra: str):
    r = umi_cli("wbc", "train", "--gpus", "2", "--device", "cpu", "-t", str(toss_file), "-o", str(out),
                "--envs", "4", "--steps-per-env", "4", "--json", *extra, timeout_s=400)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_two_gloo_ranks_keep_identical_weights_and_resume(toss_file, tmp_path):
    run = tmp_path / "run"
    result = _train(toss_file, run, "--iterations", "2")
    assert result["world_size"] == 2 and result["envs_per_rank"] == 2
    digests = result["rank_weight_digests"]
    assert len(digests) == 2 and digests[0] == digests[1]
    assert result["env_steps"] == 2 * 4 * 4  # iterations x steps x all ranks' envs
    # Rank 0 alone writes: one metrics line per iteration, one TensorBoard file, the controller.
    assert len((run / "metrics.jsonl").read_text().splitlines()) == 2
    assert len(list(run.glob("events.out.tfevents.*"))) == 1
    assert (run / "controller.pt").is_file() and json.loads((run / "train_result.json").read_text())["world_size"] == 2
    # The ranks saw different environments (seed + rank): identical weights come from averaged gradients.
    first = torch.load(run / "model_1.pt", weights_only=False)  # rsl-rl's format; written by this test just now
    resumed = _train(toss_file, run, "--iterations", "1", "--resume", str(run / "model_1.pt"))
    assert resumed["iterations"] == 3 and resumed["rank_weight_digests"][0] == resumed["rank_weight_digests"][1]
    assert resumed["env_steps"] == 3 * 4 * 4 and resumed["this_run_env_steps"] == 1 * 4 * 4
    assert resumed["rank_weight_digests"][0] != digests[0]  # it trained on
    assert (run / "model_2.pt").is_file() and first["iter"] == 1


def test_envs_that_do_not_split_over_the_ranks_are_refused(toss_file, tmp_path):
    r = umi_cli("wbc", "train", "--gpus", "2", "--device", "cpu", "-t", str(toss_file), "-o", str(tmp_path / "r"),
                "--envs", "3", "--iterations", "1")
    assert r.returncode != 0 and "does not split evenly over 2 ranks" in r.stderr


def test_a_malformed_latency_range_is_refused(toss_file, tmp_path):
    for option, bad in (("--pose-latency-ms", "60"), ("--pose-latency-ms", "60,10"), ("--pose-latency-ms", "a,b"),
                        ("--control-latency-ms", "30,10")):
        r = umi_cli("wbc", "train", "--device", "cpu", "-t", str(toss_file), "-o", str(tmp_path / "r"),
                    option, bad, "--iterations", "1")
        assert r.returncode != 0 and option in r.stderr and "0 <= LO <= HI" in r.stderr, r.stderr
        assert not (tmp_path / "r").exists()


def test_step_graphs_off_cuda_are_refused(toss_file, tmp_path):
    r = umi_cli("wbc", "train", "--device", "cpu", "-t", str(toss_file), "-o", str(tmp_path / "r"),
                "--step-graphs", "--iterations", "1")
    assert r.returncode != 0 and "--step-graphs are CUDA graphs" in r.stderr, r.stderr
    assert not (tmp_path / "r").exists()
