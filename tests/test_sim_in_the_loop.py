"""compose/sim.yaml end to end: sim + odom + wbc + the replay policy + the recorder, started by the launcher as
separate processes on real Zenoh (loopback), the committed controller tracking a toss and a pick; scored from the
MCAP read back (umi_wbc.simloop) against the offline evaluation (`umi wbc eval`) of the same trajectory.

Each test runs a copy of compose/sim.yaml on its own router port, robot name and launcher state dir, so nothing
collides with a stack the user runs.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from helpers import accepted_trajectories
from mcap_protobuf.writer import Writer

from umi_core import launcher, msgs
from umi_traj.generators import generate
from umi_wbc.controller import DEFAULT_CONTROLLER_DIR
from umi_wbc.simloop import FALLEN_TRUNK_HEIGHT_M, isolated_copy, run_episode, score_recording
from umi_wbc.train.eval import evaluate

ROOT = Path(__file__).resolve().parents[1]
UMI = [sys.executable, "-c", "from umi_core.cli import main; main()"]
TRACK_S = 15.0
STAND, TRACK, HOLD = 2.0, 3.0, 4.0


@pytest.fixture
def sim_compose(tmp_path, monkeypatch):
    """compose/sim.yaml on a free router port, its own robot name and launcher state dir."""
    monkeypatch.setenv(launcher.STATE_DIR_ENV, str(tmp_path / "state"))
    return isolated_copy(ROOT / "compose" / "sim.yaml", tmp_path)


@pytest.fixture(scope="module")
def offline_eval(tmp_path_factory):
    """``offline_eval(kind)``: the offline evaluation of the trajectory an episode replays (the training
    environment, full randomisation, 2 episodes on the CPU; ~10 s here), computed once per kind for the module:
    the toss is scored against it twice."""
    results: dict[str, dict] = {}

    def get(kind: str) -> dict:
        if kind not in results:
            path = tmp_path_factory.mktemp("offline") / f"{kind}.npz"
            generate(kind, count=1, seed=0, duration_s=TRACK_S).save(path)
            results[kind] = evaluate(DEFAULT_CONTROLLER_DIR, path, episodes=2, episode_s=TRACK_S)
        return results[kind]

    return get


def _recording_complete(s: dict) -> None:
    assert not s["truncated"], "the recording ends in a truncated record"
    assert all(n > 0 for n in s["messages"].values()), s["messages"]
    # Every 50 Hz command of the tracked span reached the file (stand-up's come on top).
    assert s["messages"]["joints/command"] >= 0.9 * 50.0 * s["tracked_s"], s["messages"]
    assert s["messages"]["sim/truth"] >= 0.9 * 200.0 * s["tracked_s"], s["messages"]


@pytest.mark.parametrize(("contacts", "trunk_z_m", "why"), [
    (["base"], 0.26, "base touched something (the trunk at 0.26 m)"),
    ([], 0.10, f"the trunk at 0.10 m, below {FALLEN_TRUNK_HEIGHT_M} m"),
    (["link6"], 0.28, None),  # the gripper may touch things
])
def test_a_recording_says_why_the_robot_counts_as_fallen(tmp_path, contacts, trunk_z_m, why):
    """The score names the rule that ended an episode: a head touching a table is not a fall to the floor."""
    path = tmp_path / "truth.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        for k, (z, touching) in enumerate([(0.28, []), (trunk_z_m, contacts), (0.28, [])]):
            m = msgs.SimTruth(sim_time_s=0.005 * k, non_foot_contacts=touching)
            m.header.stamp_ns = 1_000_000_000 + 5_000_000 * k
            m.base_in_world.position_m.z = z
            w.write_message("umi/r1/sim/truth", m, log_time=m.header.stamp_ns, publish_time=m.header.stamp_ns)
        w.finish()
    s = score_recording(path, "r1").summary
    assert s["fell"] is (why is not None) and s["fell_why"] == why


def _prop_of(kind: str) -> dict:
    """The sim's prop where a demonstration of the replayed trajectory has its object (umi_policy.sim_demos)."""
    from umi_policy.sim_demos import prop_place, standing_tcp_in_world
    from umi_sim.model import RobotModel

    ts = generate(kind, count=1, seed=0, duration_s=TRACK_S)
    tr = ts[0]
    place = prop_place(standing_tcp_in_world(RobotModel()), tr.time_s, tr.pos_m, tr.quat_wxyz, tr.gripper_width_m,
                       ts.meta["trajectories"][0])
    # The demonstrations' robot stands as the simulator's starts, settled (Backend.settle), so the loop's TCP
    # grasps it within the prop's default 4 cm (before the settling, the loop's stood 4.5 cm off: 8 cm here).
    return place


@pytest.mark.parametrize("kind", ["toss", "pick"])
def test_replayed_trajectory_is_tracked_as_in_offline_eval(sim_compose, tmp_path, offline_eval, kind):
    prop = _prop_of(kind)
    ep = run_episode(sim_compose, tmp_path / "rec", timeout_s=TRACK_S + 60.0, overrides=[
        f"policy.generate.kind={kind}", f"policy.generate.duration_s={TRACK_S:g}", f"sim.prop={json.dumps(prop)}"])
    s = ep.summary
    assert s["tracking_started"] and s["policy_done"], s["events"]
    assert s["crashed"] == [], s["crashed"]
    assert not s["fell"], f"fell {s['fell_at_s']:.1f} s into the {kind}: {s['fell_why']}"
    assert s["tracked_s"] >= TRACK_S - 0.5
    _recording_complete(s)
    # The WBC's part of the control path (state stamped -> command sent, from the recording) is a part of it.
    assert 0.0 < s["wbc_side_p50_ms"] <= s["control_path_p99_ms"], (s["wbc_side_p50_ms"], s["control_path_p99_ms"])
    offline = offline_eval(kind)
    print(json.dumps({"sim_in_the_loop": {k: s[k] for k in ("pos_err_cm", "orn_err_deg", "control_path_p99_ms",
                                                            "jitter_p99_ms")}, "offline": offline}))
    assert s["pos_err_cm"] <= 1.5 * offline["pos_err_cm"], (s["pos_err_cm"], offline["pos_err_cm"])
    # The replay closes the gripper on the object where its demonstration has it, and lets go of it: thrown by
    # the toss (the trajectory releases at 2-3 m/s and decelerates at once; the gripper is past the cube + 1 cm
    # some 20-40 ms later: 1.09 m/s in one run), set down by the pick.
    events = [e for e in s["events"] if " prop " in e]
    assert [e.split(" prop ")[1].split(" ")[0] for e in events] == ["grasped", "released", "landed"], events
    speed_mps = float(events[1].rsplit(", ", 1)[1].removesuffix(" m/s"))
    assert (speed_mps > 0.6) if kind == "toss" else (speed_mps < 0.4), events


def test_late_odometry_is_compensated_in_the_wbc(sim_compose, tmp_path, offline_eval):
    # 75 ms on odom/pose (its own 10 ms zeroed, as the latency sweep does): without compensation the default
    # controller fell in both episodes of the sweep (docs/wbc_service.md); with it (the default), it tracks as at 0 ms.
    wbc: dict = {}

    def during(t_s: float, watch) -> None:
        wbc.update(watch.metrics("wbc"))

    ep = run_episode(sim_compose, tmp_path / "rec", timeout_s=TRACK_S + 60.0, netem=["umi/*/odom/pose delay=75ms"],
                     during=during, overrides=["policy.generate.kind=toss", f"policy.generate.duration_s={TRACK_S:g}",
                                               "odom.sim.latency_s=0"])
    s = ep.summary
    assert s["tracking_started"] and s["policy_done"] and s["crashed"] == [], (s["events"], s["crashed"])
    assert not s["fell"], f"fell {s['fell_at_s']:.1f} s into the toss: {s['fell_why']}"
    assert s["tracked_s"] >= TRACK_S - 0.5
    # Every step compensated (its poses are ~75 ms old, the controller's 10): none declined (the status is 1 Hz).
    assert wbc["poses_compensated"] >= 0.8 * 50.0 * s["tracked_s"] and wbc["poses_not_compensated"] == 0, wbc
    # The warm-up before each expected trigger ran (most steps: a late trigger skips it), and never failed.
    assert wbc["warm_ups"] >= 0.5 * 50.0 * s["tracked_s"] and wbc["warm_up_errors"] == 0, wbc
    # Each step's triggering state reaches the compensator after the command, still in order, none lost.
    assert wbc["compensation_joint_state_out_of_order"] == 0, wbc
    assert wbc["compensation_joint_states"] >= 0.9 * 200.0 * s["tracked_s"], wbc
    offline = offline_eval("toss")
    assert s["pos_err_cm"] <= 1.5 * offline["pos_err_cm"], (s["pos_err_cm"], offline["pos_err_cm"])


def test_policy_killed_mid_trajectory_robot_holds_and_stands(sim_compose, tmp_path):
    """The designed outcome is HOLD (the controller keeps the last target); on a loaded machine a joint-state gap
    over 50 ms may have sent the WBC to STAND (joint-space hold of its last targets) first, then back to HOLD
    where the TCP is (a short gap) or not (a long one): either way it holds and stands, and never tracks again."""
    state: dict = {}

    def during(t_s: float, watch) -> bool:
        mode = watch.metrics("wbc").get("mode")
        if "killed_at" not in state and t_s > 3.0 and mode == TRACK:
            os.kill(launcher.child_pid(_name(sim_compose), "policy"), signal.SIGKILL)
            state["killed_at"] = t_s
        elif "killed_at" in state:
            if "held_at" not in state and mode in (HOLD, STAND):
                state["held_at"], state["held_mode"] = t_s, mode
            if "held_at" in state and mode == TRACK:
                state["tracked_again"] = True
        return "held_at" in state and t_s > state["held_at"] + 3.0 or t_s > 25.0

    ep = run_episode(sim_compose, tmp_path / "rec", timeout_s=45.0, during=during,
                     overrides=[f"policy.generate.duration_s={TRACK_S:g}"])
    s = ep.summary
    assert "killed_at" in state and "held_at" in state, (state, s["events"])
    # No new chunk: out of TRACK once the last chunk's horizon (1 s) has run out, plus a status period or two.
    assert state["held_at"] - state["killed_at"] < 2.5, state
    assert "tracked_again" not in state
    if state["held_mode"] == HOLD:  # the trajectory's end, or (a gap too short to be seen) back from one
        assert ("wbc: TRACK -> HOLD: the trajectory ended: holding its last target" in s["events"]
                or any(e.startswith("wbc: STAND -> HOLD: inputs fresh again") for e in s["events"])), s["events"]
    assert not s["fell"]
    assert s["wbc"]["mode"] in (HOLD, STAND)
    t, tcp, z = ep.series["truth_time_s"], ep.series["truth_tcp_m"], ep.series["truth_trunk_z_m"]
    last = t > t[-1] - 2.0
    # Holding: the last 2 s of truth, the TCP and the trunk still, the trunk above a fall (and, from `fell`, no
    # body but the feet and the gripper touching). Not a fixed standing height: the default controller (650
    # iterations, survival termination) tracks crouched (trunk ~0.21 m, stand-up's joint pose ~0.28 m) and holds
    # a toss's target at 0.57 m with its trunk at ~0.19 m.
    assert np.linalg.norm(tcp[last] - tcp[last].mean(axis=0), axis=-1).max() < 0.02
    assert np.ptp(z[last]) < 0.02 and z[last].min() > FALLEN_TRUNK_HEIGHT_M


def _name(compose: Path) -> str:
    return yaml.safe_load(compose.read_text())["name"]


def test_latency_sweep_injects_the_delay_and_writes_table_and_plot(sim_compose, tmp_path):
    out = tmp_path / "sweep"
    r = subprocess.run([*UMI, "latency-sweep", "--link", "joints/command", "--values", "0,25", "--episodes", "1",
                        "--trajectory-s", "4", "--compose", str(sim_compose), "--out", str(out), "--json"],
                       capture_output=True, text=True, timeout=300, env=os.environ)
    assert r.returncode == 0, r.stdout + r.stderr
    result = json.loads(r.stdout)
    rows = {row["delay_ms"]: row for row in result["table"]}
    assert set(rows) == {0.0, 25.0} and result["zeroed"] == "sim.control_latency_s=0"
    # The injected delay is what this subscriber measures on that link (sent_ns is stamped before the delay; the
    # latency is corrected by the estimated clock offset between processes, good to a fraction of a ms).
    assert rows[0.0]["link_latency_p50_ms"] < 15.0
    assert 24.0 <= rows[25.0]["link_latency_p50_ms"] < 45.0
    assert all(r["survival_pct"] == 100.0 for r in rows.values())
    assert (out / "joints_command.json").exists() and (out / "joints_command.png").stat().st_size > 10_000


def test_demo_json_keys_mcap_and_png(sim_compose, tmp_path):
    r = subprocess.run([*UMI, "demo", str(sim_compose), "--duration", "5", "--out", str(tmp_path / "demo"), "--json"],
                       capture_output=True, text=True, timeout=300, env=os.environ)
    assert r.returncode == 0, r.stdout + r.stderr
    report = json.loads(r.stdout)
    for key in ("pos_err_cm", "orn_err_deg", "fell", "duration_s", "control_path_p99_ms"):
        assert key in report, key
    assert report["ok"] and report["fell"] is False and report["tracked_s"] >= 4.5
    assert Path(report["recording"]).exists() and Path(report["png"]).stat().st_size > 10_000
    assert launcher.read_state(_name(sim_compose)) is None, "the demo left the composition running"


# How fast the swap test's stand-in diffusion policy's targets may drift (it has been measured at up to ~7 cm/s:
# docs/policy.md, "Why the step back from d").
D_DRIFT_BOUND_M_PER_S = 0.10


@pytest.fixture(scope="module")
def diffusion_checkpoint(tmp_path_factory):
    from test_policy_train import bounded_reach_checkpoint

    return bounded_reach_checkpoint(tmp_path_factory.mktemp("policy"), span_m=0.005)


def test_policy_swap_and_a_server_kill_mid_episode(tmp_path, monkeypatch, diffusion_checkpoint):
    """Three policy servers in compose/sim.yaml: replay policies "a" and "b" playing the same toss, and "d", a
    diffusion policy server (umi_policy.server on the CPU, serving test_policy_train.bounded_reach_checkpoint: a
    small low-dim policy whose chunks stay within a few cm of the TCP). The WBC follows a; `umi policy use b`
    swaps while tracking the toss's fast phase, `use a` swaps back; `use d` hands the robot to the diffusion
    server for 1.5 s (its chunks tracked by the committed controller in the physics), `use a` takes it back;
    a's process is killed: the WBC holds and fails over to b (its fallback). No fall, the tracking error stays
    bounded, and every selection event is in the recording (the WBC's status)."""
    from umi_core.record import read_messages

    monkeypatch.setenv(launcher.STATE_DIR_ENV, str(tmp_path / "state"))

    def edit(doc: dict) -> None:
        a = doc["services"]["policy"]
        a["params"]["policy_id"] = "a"
        b = yaml.safe_load(yaml.safe_dump(a))
        b["params"]["policy_id"] = "b"
        doc["services"]["policy_b"] = b
        # One torch thread: the sampler beside the sim and the WBC on a 2-core machine.
        doc["services"]["d"] = {"host": "local", "run": "umi_policy.server:PolicyServer", "restart": "no",
                                "params": {"checkpoint": str(diffusion_checkpoint), "device": "cpu", "ema": False,
                                           "cpu_threads": 1}}
        doc["services"]["wbc"]["params"].update(policy_id="a", fallback_policy="b")

    compose = isolated_copy(ROOT / "compose" / "sim.yaml", tmp_path, edit)
    state: dict = {}

    def use(name: str) -> None:
        out = subprocess.run([*UMI, "policy", "use", name, "--compose", str(compose)], capture_output=True,
                             text=True, timeout=60)
        assert out.returncode == 0, out.stderr

    # (event, seconds after the one before it, what to do): the toss's fast phase is 3-5 s into tracking, its
    # target holds still from ~5.5 s; the swaps to and from d fall in that still part.
    steps = [("b_at", 4.0, lambda: use("b")), ("a_at", 3.0, lambda: use("a")), ("d_at", 1.0, lambda: use("d")),
             ("back_at", 1.5, lambda: use("a")),
             ("killed_at", 2.0, lambda: os.kill(launcher.child_pid(_name(compose), "policy"), signal.SIGKILL))]

    def during(t_s: float, watch) -> bool:
        m = watch.metrics("wbc")
        done = [name for name, _, _ in steps if name in state]
        if done and f"{done[-1]}_done" not in state:
            state[f"{done[-1]}_done"] = t_s  # the first call after the action returned (a `use` takes seconds)
        if len(done) < len(steps):
            name, after_s, act = steps[len(done)]
            # Counted from when the action before returned: on a loaded machine a `use` call took 2 s, and the
            # kill, counted from its start, came 0.45 s after the swap back from d, inside that step's window.
            since = state[f"{done[-1]}_done"] if done else 0.0
            if t_s > since + after_s and (done or m.get("mode") == TRACK):
                act()
                state[name] = t_s
                state[f"accepted_{name}"] = accepted_trajectories(m)
        return "killed_at" in state and t_s > state["killed_at"] + 4.0 or t_s > 50.0

    # Both tosses hold their last target for long enough that b is still being followed when the episode ends,
    # however long the four `umi policy use` calls take on a loaded machine (the schedule waits for each).
    ep = run_episode(compose, tmp_path / "rec", timeout_s=90.0, during=during,
                     overrides=["policy.generate.duration_s=60", "policy_b.generate.duration_s=60"])
    s = ep.summary
    print(json.dumps({"events": s["events"], "state": state}))  # with -s: what the WBC said, if an assert fails
    assert "killed_at" in state, (state, s["events"])
    assert not s["fell"], s.get("fell_at_s")
    assert s["wbc"]["policy_swaps"] == 4.0 and s["wbc"]["policy_failovers"] == 1.0, s["wbc"]
    assert s["wbc"]["mode"] == TRACK  # following b to the end of its toss
    # d's chunks (5 Hz) were followed while it was selected.
    assert state["accepted_back_at"] >= state["accepted_d_at"] + 4, state
    # Bounded: after each swap and after the failover, the error stays at what this controller shows on the toss
    # without any swap (its fast phase, 3-5 s in, reaches ~33 cm there; the still part stays under ~5 cm); back
    # from d, the step is where d's chunks took the TCP in 1.5 s (docs/policy.md: they drift ~7 cm/s).
    # On the recording's clock: from when the WBC began to follow b, a, d, a and (the failover) b. The schedule's
    # clock starts when the test saw tracking in the WBC's 1 Hz status, which a loaded machine delays by seconds
    # (7.5 s in one CI run, where the kill's window on that clock fell into d's part).
    t, err = ep.series["time_s"], ep.series["pos_err_m"]
    changes = s["following_changes"]
    assert [server for _, server in changes] == ["a", "b", "a", "d", "a", "b"], changes
    began = {name: t_s for (name, _, _), (t_s, _) in zip(steps, changes[1:], strict=True)}
    windows = {name: float(err[(t >= began[name]) & (t < began[name] + 1.5)].max()) for name, _, _ in steps}
    d_followed_s = began["back_at"] - began["d_at"]
    print(json.dumps({"pos_err_cm": s["pos_err_cm"], "window_max_m": windows, "d_followed_s": d_followed_s,
                      "state": state}))
    assert max(windows["a_at"], windows["killed_at"]) < 0.12, windows
    # d is a stand-in (a blind policy trained for 60 steps): its targets drift, and how fast depends on the
    # weights this machine's training gave it (d's window read 2-5 cm on this VM, 10.0 and 13.6 cm in two CI
    # runs). What is bounded is the system's part: d's chunks followed without a jump (a chunk in a wrong frame
    # lands >= 0.5 m away), and the step back to a no larger than d's drift in the time d was followed.
    assert windows["d_at"] < 0.25, windows
    assert windows["back_at"] < 0.05 + D_DRIFT_BOUND_M_PER_S * d_followed_s, (windows, d_followed_s)
    # Meant for the toss's fast phase, where this controller lags by ~35 cm with no swap at all (a fall is
    # caught above): only a gross jump would exceed this. The swap comes seconds later than scheduled where the
    # test saw tracking late (above), in the still part then.
    assert windows["b_at"] < 0.6, windows
    events = {m.message.last_event for m in read_messages(ep.recording) if m.topic.endswith("/svc/wbc/status")}
    assert {"policy selected: a -> b", "policy selected: b -> a", "policy selected: a -> d",
            "policy selected: d -> a"} <= events, events
    assert any("policy server 'a'" in e and "failover: following b" in e for e in events), events
