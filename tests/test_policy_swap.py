"""Remote swap and failover (issue 6, item 5) on the robot side: the WBC follows one policy server by name,
`umi policy use` swaps it while tracking, an unknown name is refused, and when the followed server dies the WBC
holds and fails over to its fallback. Real processes (sim, odom, wbc, two replay policies), real Zenoh; the zero
controller (it holds the default pose: modes and selection are what is tested here)."""

from __future__ import annotations

import json
import sys
import time

import pytest
from helpers import umi_cli, wait_for
from test_wbc_service import line_set

from umi_robots import load_spec
from umi_wbc.stack import WbcStack, zero_controller

TRACK, HOLD = 3.0, 4.0


@pytest.fixture
def stack(tmp_path):
    zero_controller(tmp_path / "ctrl", load_spec())
    line_set(tmp_path / "line.npz", seconds=40.0)  # slow: still running when the test ends
    replay = {"trajectories": str(tmp_path / "line.npz"), "start_after_s": 2.0}
    wbc = {"controller": str(tmp_path / "ctrl"), "stand_up_s": 0.5, "policy_id": "a", "fallback_policy": "b",
           "policy_timeout_s": 1.0}
    s = WbcStack(tmp_path, wbc, policies={"pa": {**replay, "policy_id": "a"}, "pb": {**replay, "policy_id": "b"}})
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
    listed = umi_cli("policy", "list", "--connect", f"tcp/127.0.0.1:{s.port}", "--json", timeout_s=60)
    rows = {r["name"]: r for r in json.loads(listed.stdout.strip().splitlines()[-1])}
    assert {"a", "b"} <= set(rows) and rows["a"]["task"] == "replay" and rows["a"]["ready"] is True

    out, sel = cli(s, "use", "b", "--json")
    assert out.returncode == 0 and sel["selected"] == "b" and sel["previous"] == "a"
    wait_for(lambda: s.metrics().get("policy_swaps") == 1.0, 10.0, what="the swap counted")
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
