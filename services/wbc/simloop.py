"""Sim-in-the-loop episodes: a composition (compose/sim.yaml) started with the launcher, watched on the bus while
the policy plays, taken down, and scored from its MCAP recording read back.

One episode is what `umi demo`, `umi latency-sweep` and the sim-in-the-loop tests run::

    ep = run_episode("compose/sim.yaml", out_dir=Path("out"), netem=["umi/*/joints/command delay=10ms"])
    ep.summary["pos_err_cm"], ep.summary["control_path_p99_ms"], ep.recording

Tracking is scored against the simulator's truth (``sim/truth``: the TCP in the world frame, which the sim
odometry uses as the task frame), not the WBC's own estimate: the target at a truth sample's time is what the
WBC's trajectory buffer held then, rebuilt from the recorded ``ee/trajectory`` chunks in receive order with the
same buffer (umi_wbc.trajectory_buffer). Errors are averaged over the samples from the first target's time to the
last target's end, like `umi wbc eval` averages over an episode's steps.
"""

from __future__ import annotations

import math
import os
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from umi_core import launcher, msgs
from umi_core.bus import Bus, zenoh_config
from umi_core.clock import now_ns
from umi_core.compose import Compose, load
from umi_core.record import read_messages, resolve_keys
from umi_traj.rotations import quat_angle
from umi_wbc.trajectory_buffer import TrajectoryBuffer, TrajectoryRejected, validate

ALLOWED_CONTACT_BODIES = ("link6",)  # the gripper's fingers (geoms of link6) may touch things; nothing else may
FALLEN_TRUNK_HEIGHT_M = 0.15  # the trunk this low (standing: ~0.3 m) is a fall even without a contact
# Streams whose latency the episode reports (publish -> received here; netem delays included).
LINKS = ("joints/state", "joints/command", "odom/pose", "ee/state", "ee/trajectory", "camera/wrist")
# What a complete recording holds (camera/wrist only when the sim renders it).
RECORDED = ("joints/state", "joints/command", "odom/pose", "ee/state", "ee/trajectory", "sim/truth", "svc/status")
START_TIMEOUT_S = 120.0  # every service live (the first start compiles nothing, but imports torch and MuJoCo)


class EpisodeError(RuntimeError):
    """The episode could not run (a service crashed, nothing tracked...); the message says what happened."""


@dataclass
class Episode:
    summary: dict
    series: dict[str, np.ndarray] = field(default_factory=dict)  # time_s, target_pos_m, actual_pos_m, errors
    recording: Path | None = None


# --- scoring a recording -------------------------------------------------------------------------------------
def _pos(p) -> list[float]:
    return [p.x, p.y, p.z]


def _quat(o) -> list[float]:
    return [o.w, o.x, o.y, o.z]


def score_recording(path: Path, robot: str, smoothing_s: float = 0.1, until_ns: int | None = None) -> Episode:
    """Tracking error of the simulated TCP against the targets the WBC held, from one recording; truth samples
    after ``until_ns`` (when the episode was taken down: services stop one by one and the robot is damped)
    do not count."""
    # Stream keys may hold wildcards (svc/status/<service>): each recorded topic is matched against them.
    keys = [(name, zenoh.KeyExpr(k)) for name, k in zip(RECORDED, resolve_keys(RECORDED, robot), strict=True)]
    truncated: list[bool] = [False]
    counts = dict.fromkeys(RECORDED, 0)
    chunks: list[tuple[int, msgs.EETrajectory]] = []
    truth: list[msgs.SimTruth] = []
    wbc_side_ms: list[float] = []
    names: dict[str, str | None] = {}
    following = ""  # the policy server the WBC follows ('' = any)
    following_changes: list[tuple[int, str]] = []  # (receive ns, server) each time the WBC followed another
    for rec in read_messages(path, truncated=truncated):
        if rec.topic not in names:
            names[rec.topic] = next((n for n, k in keys if k.intersects(zenoh.KeyExpr(rec.topic))), None)
        name = names[rec.topic]
        if name is None:
            continue
        counts[name] += 1
        if name == "joints/command":
            h = rec.message.header
            if rec.message.mode == msgs.JointCommand.MODE_POSITION and h.stamp_ns and h.sent_ns >= h.stamp_ns:
                # The WBC stamps a command with the joint state it answers: stamp -> sent is the WBC's part of the
                # control path (the state's delivery to it, its wake-up, its step), on the host clock both share
                # in a one-host composition.
                wbc_side_ms.append((h.sent_ns - h.stamp_ns) / 1e6)
        elif name == "ee/state":
            if rec.message.following_policy_id != following:
                following_changes.append((rec.log_time_ns, rec.message.following_policy_id))
            following = rec.message.following_policy_id
        elif name == "ee/trajectory":
            # Only the chunks of the server the WBC followed when they came (its ee/state says which; with several
            # servers in a composition the others' chunks are ignored by the WBC and here). The file is in
            # receive order, so the ee/state before a chunk is the selection then (up to one 20 ms step).
            if not following or rec.message.policy_id == following:
                chunks.append((rec.log_time_ns, rec.message))
        elif name == "sim/truth" and (until_ns is None or rec.message.header.stamp_ns <= until_ns):
            truth.append(rec.message)
    truth.sort(key=lambda m: m.header.stamp_ns)
    buffer = TrajectoryBuffer(smoothing_s)
    first_target_s = None
    rows: list[tuple] = []
    fell_at_s = fell_why = None
    i = 0
    for m in truth:
        t_ns = m.header.stamp_ns
        while i < len(chunks) and chunks[i][0] <= t_ns:
            wps = chunks[i][1].waypoints
            try:
                chunk = validate([w.time_ns * 1e-9 for w in wps], [_pos(w.tcp_in_task.position_m) for w in wps],
                                 [_quat(w.tcp_in_task.orientation) for w in wps], [w.gripper_width_m for w in wps])
                buffer.replace(chunk, chunks[i][0] * 1e-9)
                first_target_s = first_target_s or float(chunk.time_s[0])
            except TrajectoryRejected:
                pass  # the WBC refused it too
            i += 1
        t_s = t_ns * 1e-9
        bad = [b for b in m.non_foot_contacts if b not in ALLOWED_CONTACT_BODIES]
        trunk_z = m.base_in_world.position_m.z
        if fell_at_s is None and (bad or trunk_z < FALLEN_TRUNK_HEIGHT_M):
            fell_at_s = t_s
            # Which rule ended it: a touch of an upright robot (its head on a table) is not a fall to the floor.
            fell_why = (f"{', '.join(bad)} touched something (the trunk at {trunk_z:.2f} m)" if bad else
                        f"the trunk at {trunk_z:.2f} m, below {FALLEN_TRUNK_HEIGHT_M} m")
        if buffer.empty or first_target_s is None or not first_target_s <= t_s <= buffer.end_s:
            continue
        pos, quat, _ = buffer.sample(t_s)
        actual_p = np.array(_pos(m.tcp_in_world.position_m))
        actual_q = np.array(_quat(m.tcp_in_world.orientation))
        rows.append((t_s, *pos, *actual_p, float(np.linalg.norm(actual_p - pos)), float(quat_angle(quat, actual_q))))
    summary: dict = {"recording": str(path), "truncated": truncated[0], "messages": counts,
                     "fell": fell_at_s is not None, "fell_why": fell_why, "tracked_s": 0.0}
    if wbc_side_ms:
        summary["wbc_side_p50_ms"], summary["wbc_side_p99_ms"] = (float(v) for v in np.percentile(wbc_side_ms,
                                                                                                  [50, 99]))
    if not rows:
        summary.update(pos_err_cm=float("nan"), orn_err_deg=float("nan"))
        return Episode(summary, {}, path)
    a = np.asarray(rows)
    t0 = a[0, 0]
    series = {"time_s": a[:, 0] - t0, "target_pos_m": a[:, 1:4], "actual_pos_m": a[:, 4:7],
              "pos_err_m": a[:, 7], "orn_err_rad": a[:, 8],
              # every truth sample, tracked or not (what the robot did before and after the targets)
              "truth_time_s": np.array([m.header.stamp_ns * 1e-9 for m in truth]) - t0,
              "truth_tcp_m": np.array([_pos(m.tcp_in_world.position_m) for m in truth]),
              "truth_trunk_z_m": np.array([m.base_in_world.position_m.z for m in truth])}
    summary.update(pos_err_cm=float(a[:, 7].mean() * 100.0), orn_err_deg=float(np.degrees(a[:, 8].mean())),
                   pos_err_p95_cm=float(np.percentile(a[:, 7], 95) * 100.0),
                   tracked_s=float(a[-1, 0] - t0), fell_at_s=None if fell_at_s is None else fell_at_s - t0,
                   # When the WBC began to follow each server, on the series' clock (a swap, a failover).
                   following_changes=[(float(t_ns * 1e-9 - t0), server) for t_ns, server in following_changes])
    return Episode(summary, series, path)


def plot_episode(ep: Episode, png: Path, title: str = "") -> Path:
    """Target vs actual TCP path (top view and height over time) and the errors over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = ep.series
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    if s:
        t, tgt, act = s["time_s"], s["target_pos_m"], s["actual_pos_m"]
        ax[0].plot(tgt[:, 0], tgt[:, 1], label="target", lw=2)
        ax[0].plot(act[:, 0], act[:, 1], label="actual", lw=1)
        ax[0].set(xlabel="x (m, task frame)", ylabel="y (m)", title="TCP path, top view")
        ax[0].set_aspect("equal", adjustable="datalim")
        ax[1].plot(t, tgt[:, 2], label="target", lw=2)
        ax[1].plot(t, act[:, 2], label="actual", lw=1)
        ax[1].set(xlabel="time (s)", ylabel="z (m)", title="TCP height")
        ax[2].plot(t, s["pos_err_m"] * 100.0, label="position (cm)")
        ax[2].plot(t, np.degrees(s["orn_err_rad"]), label="orientation (deg)")
        ax[2].set(xlabel="time (s)", title="tracking error")
        for a in ax:
            a.legend()
            a.grid(alpha=0.3)
    m = ep.summary
    nan = float("nan")
    fig.suptitle(title or f"pos {m.get('pos_err_cm', nan):.1f} cm, orn {m.get('orn_err_deg', nan):.1f} deg, "
                 f"fell: {m.get('fell')}")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


# --- running one --------------------------------------------------------------------------------------------
def stall_process(pid: int, seconds: float) -> None:
    """Freeze a process for ``seconds`` (SIGSTOP ... SIGCONT): what a starved or preempted service looks like to
    the others."""
    os.kill(pid, signal.SIGSTOP)
    try:
        time.sleep(seconds)
    finally:
        os.kill(pid, signal.SIGCONT)


def isolated_copy(compose: str | Path, work_dir: Path, edit: Callable[[dict], None] | None = None) -> Path:
    """A copy of a one-host sim composition on a free router port, with its own name and robot (so it does not
    meet a stack the user runs); ``edit`` may change the parsed document first. The launcher's state dir is the
    caller's ($UMI_STATE_DIR)."""
    import yaml

    from umi_core.bench import free_port

    doc = yaml.safe_load(Path(compose).read_text())
    port = free_port()
    doc["name"] = doc["robot"] = f"sil{port}"
    doc["network"]["router"]["listen"] = [f"tcp/127.0.0.1:{port}"]
    for host in doc["network"]["hosts"].values():
        host["connect"] = [f"tcp/127.0.0.1:{port}"]
    if edit is not None:
        edit(doc)
    work_dir.mkdir(parents=True, exist_ok=True)
    path = work_dir / f"{doc['name']}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path



class _Watch:
    """What this process sees on the bus while the episode runs: service statuses, per-link latency (the
    subscribers' statistics) and the control path (a joint state's send -> the command answering it, received
    here: both on this host's clock)."""

    def __init__(self, bus: Bus, robot: str):
        self.statuses: dict[str, msgs.ServiceStatus] = {}
        self.events: list[tuple[str, str]] = []
        self._sent: dict[int, int] = {}
        self.path_ms: list[float] = []
        self.links = {name: bus.subscriber(name, robot=robot) for name in LINKS}
        bus.subscriber("svc/status", self._on_status, robot=robot)
        bus.subscriber("joints/state", self._on_state, robot=robot)
        bus.subscriber("joints/command", self._on_command, robot=robot)

    def _on_status(self, m: msgs.ServiceStatus) -> None:
        self.statuses[m.name] = m
        if m.last_event and (not self.events or self.events[-1] != (m.name, m.last_event)):
            self.events.append((m.name, m.last_event))

    def _on_state(self, m: msgs.JointState) -> None:
        self._sent[m.header.stamp_ns] = m.header.sent_ns
        if len(self._sent) > 4000:
            for k in list(self._sent)[:2000]:
                del self._sent[k]

    def _on_command(self, m: msgs.JointCommand) -> None:
        received = now_ns()
        t = self._sent.get(m.header.stamp_ns)
        if t is not None and m.mode == msgs.JointCommand.MODE_POSITION:
            self.path_ms.append((received - t) / 1e6)

    def metrics(self, service: str) -> dict[str, float]:
        st = self.statuses.get(service)
        return dict(st.metrics) if st is not None else {}

    def live(self, services) -> bool:
        return all(s in self.statuses and self.statuses[s].state in (msgs.ServiceStatus.STATE_RUNNING,
                                                                     msgs.ServiceStatus.STATE_DEGRADED)
                   for s in services)


def _crashed(name: str) -> list[str]:
    exited = launcher.exited_children(name)
    return ["supervisor"] if exited is None else [c["name"] for c in exited]


def _router_endpoints(comp: Compose) -> list[str]:
    if comp.network.router is None:
        raise EpisodeError(f"{comp.path}: a sim-in-the-loop episode joins through the composition's router "
                           "(network.router); this one has none")
    return [e.replace("0.0.0.0", "127.0.0.1") for e in comp.network.router.listen]


def _link_stats(watch: _Watch) -> dict[str, dict[str, float]]:
    links = {}
    for name, sub in watch.links.items():
        snap = sub.stats.snapshot()
        if snap.received:
            links[name] = {"rate_hz": round(snap.rate_hz, 1), "received": snap.received,
                           "latency_p50_ms": snap.latency_p50_ms, "latency_p99_ms": snap.latency_p99_ms}
    return links


def _pct(a, q: float) -> float:
    return float(np.percentile(a, q)) if len(a) else float("nan")


def run_episode(
    compose: str | Path,
    out_dir: Path,
    *,
    overrides: list[str] | None = None,
    netem: list[str] | None = None,
    timeout_s: float = 120.0,
    settle_s: float = 1.0,
    during: Callable[[float, _Watch], bool | None] | None = None,
    log: Callable[[str], None] | None = None,
) -> Episode:
    """Bring the composition up (recording into ``out_dir``), wait until the policy service reports ``done``
    (+ ``settle_s``), take it down, score the recording. ``during(seconds_since_tracking, watch)`` is called
    every 0.1 s once tracking started (a test kills a service from there); when it returns True the episode
    ends."""
    out_dir.mkdir(parents=True, exist_ok=True)
    say = log or (lambda _text: None)
    comp = load(compose, overrides, check_params=False)
    for needed in ("sim", "wbc", "policy", "recorder"):
        if needed not in comp.services:
            raise EpisodeError(f"{compose} has no {needed!r} service: a sim-in-the-loop episode needs sim, odom, "
                               "wbc, policy and recorder (see compose/sim.yaml)")
    recording = out_dir / f"{comp.name}-{time.strftime('%Y%m%d-%H%M%S')}.mcap"
    overrides = [*(overrides or []), f"recorder.output={recording}"]  # for the launcher; nothing here reads it
    smoothing_s = float(comp.services["wbc"].params.get("smoothing_s", 0.1))
    endpoints = _router_endpoints(comp)
    started = time.monotonic()
    bus = None
    launcher.up(compose, overrides=overrides, netem_specs=netem or [], detach=True, out=_Lines(say))
    try:
        # A client of the composition's router, which is up once launcher.up returns.
        bus = Bus(zenoh_config(mode="client", connect=endpoints), robot=comp.robot, source="umi-episode")
        watch = _Watch(bus, comp.robot)
        deadline = time.monotonic() + START_TIMEOUT_S
        while not watch.live(comp.services):
            if time.monotonic() > deadline or _crashed(comp.name):
                missing = sorted(s for s in comp.services if not watch.live([s]))
                raise EpisodeError(f"not live within {START_TIMEOUT_S:g} s: {', '.join(missing)} "
                                   f"(crashed: {', '.join(_crashed(comp.name)) or 'none'}); see the logs in "
                                   f"{launcher.composition_dir(comp.name)}")
            time.sleep(0.1)
        say(f"{comp.name}: every service live after {time.monotonic() - started:.1f} s")
        deadline = time.monotonic() + timeout_s
        tracking_since = None
        done_at = None
        links: dict = {}
        while True:
            now = time.monotonic()
            mode = watch.metrics("wbc").get("mode")
            if tracking_since is None and mode == 3.0:
                tracking_since = now
                watch.path_ms.clear()  # the control path while tracking (not stand-up's first commands)
                say("the WBC is tracking the policy's trajectory")
            if during is not None and tracking_since is not None and during(now - tracking_since, watch):
                break
            if done_at is None and watch.metrics("policy").get("done") == 1.0:
                done_at = now
                links = _link_stats(watch)  # rates over the last 2 s while everything still ran
            if done_at is not None and now - done_at >= settle_s:
                break
            if now > deadline:
                say(f"the policy did not finish within {timeout_s:g} s; stopping")
                break
            time.sleep(0.1)
        wbc_status = watch.statuses.get("wbc")
        links = links or _link_stats(watch)
        wbc_metrics = watch.metrics("wbc")
        sim_metrics = watch.metrics("sim")
        events = list(watch.events)
        path_ms = np.asarray(watch.path_ms)
        crashed = _crashed(comp.name)
        ended_ns = now_ns()
    finally:
        try:
            launcher.down(comp.name)
        except launcher.LaunchError:
            pass
        if bus is not None:
            bus.close()
    ep = score_recording(recording, comp.robot, smoothing_s, until_ns=ended_ns)
    ep.summary.update(
        duration_s=time.monotonic() - started,
        policy_done=done_at is not None,
        tracking_started=tracking_since is not None,
        # The control path where the command lands: the simulator's age of the joint-state stamp each position
        # command carries (its last 1000 commands); and as this process sees it, while tracking.
        control_path_p50_ms=sim_metrics.get("command_age_p50_ms", float("nan")),
        control_path_p99_ms=sim_metrics.get("command_age_p99_ms", float("nan")),
        observer_path_p50_ms=_pct(path_ms, 50), observer_path_p99_ms=_pct(path_ms, 99),
        jitter_p99_ms=wbc_status.period_jitter_p99_ms if wbc_status is not None else float("nan"),
        links=links, wbc=wbc_metrics, events=[f"{s}: {e}" for s, e in dict.fromkeys(events)],
        crashed=[c for c in crashed if c != "supervisor"], netem=list(netem or []),
    )
    return ep


class _Lines:
    """A file-like ``out`` for launcher.up that passes whole lines to a callback."""

    def __init__(self, say: Callable[[str], None]):
        self._say = say

    def write(self, text: str) -> int:
        for line in text.splitlines():
            if line.strip():
                self._say(line)
        return len(text)

    def flush(self) -> None:
        pass


def finite_or_none(summary: dict) -> dict:
    """The summary with NaN replaced by None (JSON has no NaN)."""
    def fix(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: fix(x) for k, x in v.items()}
        if isinstance(v, list):
            return [fix(x) for x in v]
        return v
    return fix(summary)
