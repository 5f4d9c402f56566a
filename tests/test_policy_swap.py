"""Remote swap and failover (issue 6, item 5) on the robot side: the WBC follows one policy server by name,
`umi policy use` swaps it while tracking, an unknown name is refused, and when the followed server dies the WBC
holds and fails over to its fallback. Real processes (sim, odom, wbc, trajectory-replay policies "a" and "b", the
fallback, and a diffusion policy server "d"), real Zenoh; the zero controller (it holds the default pose: modes
and selection are what is tested here).

"d" serves test_policy_train.bounded_reach_checkpoint: a small policy trained here for 60 CPU steps whose targets
stay within a few cm and degrees of the TCP. (With UMI's identity normalisation of the 6D rotation, 60 steps
leave its rotations arbitrary, 1-3 rad off, and 1000 steps still left a 23 deg median error on this CPU.)"""

from __future__ import annotations

import json
import sys
import time

import pytest
from helpers import accepted_trajectories, umi_cli, wait_for
from test_policy_train import bounded_reach_checkpoint
from test_wbc_service import line_set

from umi_robots import load_spec
from umi_wbc.stack import WbcStack, zero_controller

TRACK, HOLD = 3.0, 4.0


@pytest.fixture(scope="module")
def diffusion_checkpoint(tmp_path_factory):
    return bounded_reach_checkpoint(tmp_path_factory.mktemp("policy"))


@pytest.fixture
def stack(tmp_path, diffusion_checkpoint):
    zero_controller(tmp_path / "ctrl", load_spec())
    line_set(tmp_path / "line.npz", seconds=40.0)  # slow: still running when the test ends
    replay = {"trajectories": str(tmp_path / "line.npz"), "start_after_s": 2.0}
    wbc = {"controller": str(tmp_path / "ctrl"), "stand_up_s": 0.5, "policy_id": "a", "fallback_policy": "b",
           "policy_timeout_s": 1.0}
    s = WbcStack(tmp_path, wbc, policies={"pa": {**replay, "policy_id": "a"}, "pb": {**replay, "policy_id": "b"}},
                 policy_servers={"d": {"checkpoint": str(diffusion_checkpoint), "device": "cpu", "ema": False}})
    with s:
        yield s
    for log in s.logs.values():
        sys.stderr.write(log)


def cli(s: WbcStack, *args: str):
    out = umi_cli("policy", *args, "--connect", f"tcp/127.0.0.1:{s.port}", "--robot", s.robot, timeout_s=60)
    return out, (json.loads(out.stdout.strip().splitlines()[-1]) if out.stdout.strip() else None)


def test_swap_refuse_and_fail_over_while_tracking(stack):
    s = stack
    wait_for(lambda: s.metrics().get("mode") == TRACK, 120.0, what="the WBC tracking policy a")
    out, st = cli(s, "status", "--json")
    assert out.returncode == 0, out.stderr
    assert st["selected"] == "a" and st["fallback"] == "b" and set(st["live"]) >= {"a", "b"}
    wait_for(lambda: "d" in cli(s, "status", "--json")[1]["live"], 60.0, what="the diffusion server announced")
    listed = umi_cli("policy", "list", "--connect", f"tcp/127.0.0.1:{s.port}", "--json", timeout_s=60)
    rows = {r["name"]: r for r in json.loads(listed.stdout.strip().splitlines()[-1])}
    assert {"a", "b", "d"} <= set(rows) and rows["a"]["task"] == "replay" and rows["a"]["ready"] is True
    assert rows["d"]["task"] == "cup" and rows["d"]["ready"] is True  # the diffusion server, after its warm-up

    # To the diffusion server and back, while tracking: its chunks are followed, and ee/state says so.
    ee = s.bus.subscriber("ee/state")
    wait_for(lambda: ee.latest is not None and ee.latest.following_policy_id == "a", 5.0, what="ee/state: a")
    out, sel = cli(s, "use", "d", "--json")
    assert out.returncode == 0 and sel["selected"] == "d" and sel["previous"] == "a"
    wait_for(lambda: ee.latest.following_policy_id == "d", 2.0, what="ee/state: following d")
    before = s.metrics()
    wait_for(lambda: accepted_trajectories(s.metrics()) >= accepted_trajectories(before) + 3, 10.0,
             what="d's chunks (5 Hz) followed")
    out, sel = cli(s, "use", "a", "--json")
    assert out.returncode == 0 and sel["selected"] == "a"
    # (A stale joint state on a loaded machine may send the WBC to STAND for a moment; the next chunk resumes.)
    wait_for(lambda: s.metrics().get("mode") == TRACK, 10.0, what="tracking a again")
    assert not [e for e in (st_.last_event for st_ in s.statuses["wbc"]) if "refused" in e and " rad " in e]

    out, sel = cli(s, "use", "b", "--json")
    assert out.returncode == 0 and sel["selected"] == "b" and sel["previous"] == "a"
    wait_for(lambda: s.metrics().get("policy_swaps") == 3.0, 10.0, what="the swaps counted (d, a, b)")
    time.sleep(1.5)
    assert s.metrics()["mode"] == TRACK  # b's chunks are followed (blended in), no hold
    out, sel = cli(s, "use", "nope", "--json")
    assert out.returncode != 0 and "no live policy server named 'nope'" in out.stderr and sel["selected"] == "b"
    out, sel = cli(s, "use", "a", "--json")
    assert out.returncode == 0 and sel["selected"] == "a"

    # The followed server dies: the WBC holds, then follows the fallback.
    s.procs["pa"].kill()
    wait_for(lambda: s.metrics().get("policy_failovers") == 1.0, 20.0, what="the failover to b")
    m = s.metrics()
    assert m["policy_losses"] == 1.0
    wait_for(lambda: s.metrics().get("mode") == TRACK, 10.0, what="tracking b after the failover")
    out, st = cli(s, "status", "--json")
    assert st["selected"] == "b" and "a" not in st["live"]
    events = [st_.last_event for st_ in s.statuses["wbc"]]
    assert any(e.startswith("TRACK -> HOLD: ") and "policy server 'a'" in e and "failover: following b" in e
               for e in events), sorted(set(events))
    assert "policy selected: a -> b" in events and "policy selected: b -> a" in events
