"""Recording to MCAP and replaying, with real Zenoh sessions on loopback.

The publisher runs in a subprocess (this file run as a script: ``python tests/test_record.py publish ...``), so
recorder and publisher talk over TCP as they would on the robot. Each test picks its own free ports.

joints/state has the CONTROL QoS (congestion: drop): on a loaded machine Zenoh may drop a few of them on the
publishing side, by design. So the tests ask for "nearly all, in order, each one exact" rather than "all".
"""

from __future__ import annotations

import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT / "src"), "UMI_LOG": "WARNING"}
CLI = "from umi_core.cli import app, record_cmd; app()"  # `umi` without depending on the other CLI modules

JOINTS_HZ = 200.0
TRAJ_EVERY = 40  # one trajectory per 40 joint states: 5 Hz
N_JOINTS = 18


# --- the publisher subprocess ------------------------------------------------------------------------------
def joint_values(k: int) -> list[float]:
    return [k + 0.01 * j for j in range(N_JOINTS)]


def publisher_main(argv: list[str]) -> None:
    """publish PORT COUNT [--bad]: listen on PORT, wait for subscribers to both keys, publish COUNT joint states
    at 200 Hz (0 = until killed) and a trajectory every 40th, then (--bad) two samples the recorder must skip."""
    import zenoh

    from umi_core import msgs
    from umi_core.bus import Bus, zenoh_config
    from umi_core.service import RateLoop

    port, count, bad = int(argv[0]), int(argv[1]), "--bad" in argv
    bus = Bus(zenoh_config(mode="peer", listen=[f"tcp/127.0.0.1:{port}"]), robot="go2", source="test-pub")
    try:
        joints = bus.publisher("joints/state")
        traj = bus.publisher("ee/trajectory")
        print("ready", flush=True)
        probes = [bus.session.declare_publisher(p.key) for p in (joints, traj)]
        deadline_s = time.monotonic() + 15.0
        while not all(p.matching_status.matching for p in probes):
            if time.monotonic() > deadline_s:
                print("no subscriber", flush=True)
                return
            time.sleep(0.01)
        for p in probes:
            p.undeclare()
        print("matched", flush=True)
        loop = RateLoop(JOINTS_HZ)
        k = 0
        while count == 0 or k < count:
            loop.wait()
            k += 1
            joints.publish(msgs.JointState(position_rad=joint_values(k), gripper_width_m=k * 1e-4,
                                           foot_contact=[k % 2 == 0] * 4))
            if k % TRAJ_EVERY == 1:
                g = k // TRAJ_EVERY + 1
                stamp_ns = time.time_ns()
                t = msgs.EETrajectory(policy_id="test-policy", generation=g)
                for i in range(3):
                    wp = t.waypoints.add(time_ns=stamp_ns + i * 100_000_000, gripper_width_m=g * 0.01)
                    wp.tcp_in_task.position_m.x = g + i
                traj.publish(t, stamp_ns=stamp_ns)
        if bad:
            block = zenoh.CongestionControl.BLOCK  # these two must arrive: the test counts them
            bus.session.put(joints.key, b"hello", encoding=zenoh.Encoding.TEXT_PLAIN, congestion_control=block)
            bus.session.put(joints.key, b"\xff\xff\xff", encoding=joints.stream.encoding,
                            congestion_control=block)
        print(f"done {joints.sent} {traj.sent}", flush=True)
        time.sleep(0.5)  # let the last samples leave before the session closes
    finally:
        bus.close()


if __name__ == "__main__" and len(sys.argv) > 1 and sys.argv[1] == "publish":
    publisher_main(sys.argv[2:])
    sys.exit(0)


# --- helpers -----------------------------------------------------------------------------------------------
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Proc:
    """A subprocess whose stdout lines can be waited for."""

    def __init__(self, args: list[str], **kwargs):
        self.p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
                                  cwd=ROOT, **kwargs)
        self.lines: queue.Queue[str] = queue.Queue()
        self.stderr = ""
        threading.Thread(target=self._pump, daemon=True).start()
        threading.Thread(target=self._pump_err, daemon=True).start()

    def _pump(self) -> None:
        for line in self.p.stdout:
            self.lines.put(line.strip())

    def _pump_err(self) -> None:
        self.stderr = self.p.stderr.read()

    def expect(self, prefix: str, timeout_s: float = 10.0) -> str:
        deadline_s = time.monotonic() + timeout_s
        while True:
            remaining_s = deadline_s - time.monotonic()
            if remaining_s <= 0:
                raise AssertionError(f"no line {prefix!r}... within {timeout_s} s; stderr: {self.stderr}")
            try:
                line = self.lines.get(timeout=min(remaining_s, 0.1))
            except queue.Empty:
                if self.p.poll() is not None and self.lines.empty():
                    time.sleep(0.1)  # let the stderr pump finish
                    raise AssertionError(f"exited ({self.p.returncode}) before {prefix!r}: {self.stderr}") from None
                continue
            if line.startswith(prefix):
                return line

    def kill(self) -> None:
        if self.p.poll() is None:
            self.p.kill()
        self.p.wait(timeout=10)


def start_publisher(port: int, count: int, bad: bool = False) -> Proc:
    pub = Proc([sys.executable, __file__, "publish", str(port), str(count)] + (["--bad"] if bad else []))
    pub.expect("ready")
    return pub


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", CLI, *args], capture_output=True, text=True, env=ENV, cwd=ROOT,
                          check=False, timeout=30)


def wait_for(predicate, timeout_s: float, what: str) -> None:
    deadline_s = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline_s:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.02)


def wait_quiet(count, expected: int, quiet_s: float, timeout_s: float) -> None:
    """Until count() reaches ``expected``, or stays unchanged for ``quiet_s`` (some were dropped)."""
    deadline_s = time.monotonic() + timeout_s
    last, last_change_s = count(), time.monotonic()
    while last < expected and time.monotonic() - last_change_s < quiet_s:
        if time.monotonic() > deadline_s:
            raise AssertionError(f"still receiving after {timeout_s} s")
        time.sleep(0.02)
        n = count()
        if n != last:
            last, last_change_s = n, time.monotonic()


def wait_matching(bus, keys: list[str], timeout_s: float = 10.0) -> None:
    probes = [bus.session.declare_publisher(k) for k in keys]
    try:
        wait_for(lambda: all(p.matching_status.matching for p in probes), timeout_s, f"subscribers on {keys}")
    finally:
        for p in probes:
            p.undeclare()


# --- a recording shared by the content and replay tests ----------------------------------------------------
N_RECORDED = 400  # 2 s at 200 Hz
N_TRAJ = (N_RECORDED - 1) // TRAJ_EVERY + 1


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    from umi_core.bus import Bus, zenoh_config
    from umi_core.record import Recorder

    port = free_port()
    out_dir = tmp_path_factory.mktemp("rec")
    pub = start_publisher(port, N_RECORDED, bad=True)
    bus = Bus(zenoh_config(mode="peer", connect=[f"tcp/127.0.0.1:{port}"]), robot="go2", source="test-rec")
    try:
        recorder = Recorder(bus, out_dir / "sub" / "run-{time}.mcap", ["joints/state", "ee/trajectory"],
                            flush_interval_s=0.5)
        recorder.start()
        pub.expect("matched")
        done = pub.expect("done", timeout_s=15.0)
        pub.p.wait(timeout=10)
        # The two bad samples are sent last, so once they are counted everything before them has arrived.
        wait_for(lambda: recorder.stats().dropped_total >= 2, 5.0, "the recorder to receive everything")
        stats = recorder.stop()
    finally:
        bus.close()
        pub.kill()
    assert done == f"done {N_RECORDED} {N_TRAJ}"
    return recorder.path, stats


def test_record_contents(recording):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    from umi_core import msgs
    from umi_core.record import read_messages

    path, stats = recording
    assert path.parent.name == "sub" and path.name.startswith("run-") and "{time}" not in path.name
    assert set(stats.by_topic) == {"umi/go2/joints/state", "umi/go2/ee/trajectory"}
    assert 0.95 * N_RECORDED <= stats.by_topic["umi/go2/joints/state"] <= N_RECORDED
    assert stats.by_topic["umi/go2/ee/trajectory"] == N_TRAJ  # COMMAND QoS: blocks rather than drops
    assert stats.dropped == {"wrong_encoding": 1, "undecodable": 1}

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == stats.messages
        assert summary.chunk_indexes, "a chunked file with an index, so readers can seek"
        schemas = {s.name: s.encoding for s in summary.schemas.values()}
        assert schemas == {"umi.v1.JointState": "protobuf", "umi.v1.EETrajectory": "protobuf"}
        channels = {c.topic: (summary.schemas[c.schema_id].name, c.message_encoding)
                    for c in summary.channels.values()}
        assert channels == {"umi/go2/joints/state": ("umi.v1.JointState", "protobuf"),
                            "umi/go2/ee/trajectory": ("umi.v1.EETrajectory", "protobuf")}
        # Decoded from the schema stored in the file (dynamic classes, not ours): the file stands on its own.
        joints, trajs = [], []
        for _schema, channel, message, decoded in reader.iter_decoded_messages():
            assert type(decoded) is not msgs.JointState and type(decoded) is not msgs.EETrajectory
            assert message.publish_time == decoded.header.sent_ns
            assert message.log_time >= decoded.header.sent_ns  # received after it was sent (same clock)
            (joints if channel.topic.endswith("joints/state") else trajs).append(decoded)
    seqs = [m.header.seq for m in joints]
    assert len(seqs) == stats.by_topic["umi/go2/joints/state"]
    assert seqs == sorted(set(seqs)) and set(seqs) <= set(range(1, N_RECORDED + 1)), "in order, no duplicates"
    for m in joints:
        k = m.header.seq
        assert list(m.position_rad) == joint_values(k)
        assert m.gripper_width_m == pytest.approx(k * 1e-4)
        assert list(m.foot_contact) == [k % 2 == 0] * 4
        assert m.header.source == "test-pub"
    assert [t.generation for t in trajs] == list(range(1, N_TRAJ + 1))
    for t in trajs:
        assert t.policy_id == "test-policy" and len(t.waypoints) == 3
        assert [wp.time_ns - t.header.stamp_ns for wp in t.waypoints] == [0, 100_000_000, 200_000_000]
        assert [wp.tcp_in_task.position_m.x for wp in t.waypoints] == [t.generation + i for i in range(3)]

    # Our reader gives the same messages, as our own classes.
    ours = list(read_messages(path))
    assert len(ours) == stats.messages
    got_joints = [r.message for r in ours if r.topic == "umi/go2/joints/state"]
    assert all(type(m) is msgs.JointState for m in got_joints)
    assert [m.SerializeToString() for m in got_joints] == [m.SerializeToString() for m in joints]
    assert {r.schema_name for r in ours} == {"umi.v1.JointState", "umi.v1.EETrajectory"}
    assert all(r.publish_time_ns == r.message.header.sent_ns for r in ours)


def test_sigkilled_cli_recording_is_readable(tmp_path):
    from mcap.exceptions import EndOfFile
    from mcap.reader import NonSeekingReader
    from mcap_protobuf.decoder import DecoderFactory

    from umi_core.record import read_messages

    port = free_port()
    out = tmp_path / "killed.mcap"
    flush_interval_s = 0.5
    pub = start_publisher(port, 0)
    recorder = Proc([sys.executable, "-c", CLI, "record", "-o", str(out),
                     "--flush-interval", str(flush_interval_s), "--connect", f"tcp/127.0.0.1:{port}"])
    try:
        pub.expect("matched")
        time.sleep(2.5)  # let it record a while (the kill is the point, not a wait for a condition)
        recorder.p.send_signal(signal.SIGKILL)
        kill_ns = time.time_ns()
        recorder.p.wait(timeout=10)
    finally:
        recorder.kill()
        pub.kill()
    assert out.read_bytes()[-8:] != b"\x89MCAP0\r\n", "a killed writer wrote no footer"

    truncated = [False]
    records = list(read_messages(out, truncated=truncated))
    assert truncated == [True]
    joints = [r.message for r in records if r.topic == "umi/go2/joints/state"]
    assert joints, "the flushed chunks are in the file"
    seqs = [m.header.seq for m in joints]
    assert seqs == sorted(set(seqs)), "in the order sent, no duplicates"
    for m in joints:
        assert list(m.position_rad) == joint_values(m.header.seq)
    # Everything sent before the last flush that can have happened before the kill (coarse: one interval of
    # margin for scheduling on a loaded machine) must be there.
    first_sent_ns = joints[0].header.sent_ns
    sent_before_flush = JOINTS_HZ * ((kill_ns - first_sent_ns) / 1e9 - 2 * flush_interval_s)
    assert sent_before_flush > 100
    assert len(joints) >= 0.8 * sent_before_flush

    # The schemas are in the file (decodable without our classes) even without a summary.
    names = set()
    with open(out, "rb") as f:
        try:
            for schema, channel, _m, decoded in NonSeekingReader(f, decoder_factories=[DecoderFactory()]) \
                    .iter_decoded_messages(log_time_order=False):
                names.add((channel.topic, schema.name, schema.encoding))
                assert channel.topic.endswith("ee/trajectory") or len(decoded.position_rad) == N_JOINTS
        except EndOfFile:
            pass
    assert ("umi/go2/joints/state", "umi.v1.JointState", "protobuf") in names


def _replay_into_subscriber(path, speed: float, restamp: bool):
    from umi_core.bus import Bus, zenoh_config
    from umi_core.record import replay

    port = free_port()
    player = Bus(zenoh_config(mode="peer", listen=[f"tcp/127.0.0.1:{port}"]), robot="go2", source="test-replay")
    sink = Bus(zenoh_config(mode="peer", connect=[f"tcp/127.0.0.1:{port}"]), robot="go2", source="test-sink")
    got: dict[str, list] = {"joints/state": [], "ee/trajectory": []}
    try:
        for name, lst in got.items():
            sink.subscriber(name, lambda m, lst=lst: lst.append((time.monotonic(), m)))
        wait_matching(player, ["umi/go2/joints/state", "umi/go2/ee/trajectory"])
        start_ns = time.time_ns()
        stats = replay(player, path, speed=speed, restamp=restamp)
        # Everything is sent when replay() returns; wait until all arrived or (a few dropped) nothing more comes.
        wait_quiet(lambda: sum(len(v) for v in got.values()), stats.published, 0.3, 5.0)
    finally:
        sink.close()
        player.close()
    return stats, got, start_ns, player


def test_replay_timing_and_restamping(recording):
    from umi_core.record import read_messages

    path, _ = recording
    original: dict[str, list] = {"joints/state": [], "ee/trajectory": []}
    for r in read_messages(path):
        original[r.topic.removeprefix("umi/go2/")].append(r)
    log_times_ns = [r.log_time_ns for recs in original.values() for r in recs]
    first_log_ns = min(log_times_ns)
    assert (max(log_times_ns) - first_log_ns) / 1e9 > 1.5

    for speed, restamp in ((1.0, False), (2.0, True)):
        stats, got, start_ns, player = _replay_into_subscriber(path, speed, restamp)
        assert stats.published == sum(len(v) for v in original.values()) and stats.skipped == {}
        assert len(got["ee/trajectory"]) == len(original["ee/trajectory"])
        assert len(got["joints/state"]) >= 0.95 * len(original["joints/state"])
        for name, received in got.items():
            # The replayer numbers each key's messages 1, 2, 3... in recorded order: seq k is the k-th recorded.
            seqs = [m.header.seq for _, m in received]
            assert seqs == sorted(set(seqs)) and seqs[0] >= 1 and seqs[-1] <= len(original[name])
            offsets_ns = set()
            for _, m in received:
                orig = original[name][m.header.seq - 1].message
                assert m.header.sent_ns >= start_ns, "sent_ns is the time of the replay"
                assert (m.header.source, m.header.host) == (player.source, player.host)
                offsets_ns.add(m.header.stamp_ns - orig.header.stamp_ns)
                if name == "joints/state":
                    assert list(m.position_rad) == list(orig.position_rad)
                else:
                    assert m.generation == orig.generation
                    assert [wp.time_ns - m.header.stamp_ns for wp in m.waypoints] == \
                           [wp.time_ns - orig.header.stamp_ns for wp in orig.waypoints]
            assert len(offsets_ns) == 1, "every stamp moved by the same amount"
            offset_ns = offsets_ns.pop()
            if restamp:
                # The recording's first message is stamped (about) when the replay started.
                assert abs(offset_ns - (start_ns - first_log_ns)) < 1e9
            else:
                assert offset_ns == 0
        # Timing: between the first and last joint state received, as far apart as recorded / speed.
        joints = got["joints/state"]
        (t0_s, m0), (t1_s, m1) = joints[0], joints[-1]
        recorded_s = (original["joints/state"][m1.header.seq - 1].log_time_ns
                      - original["joints/state"][m0.header.seq - 1].log_time_ns) / 1e9
        assert t1_s - t0_s == pytest.approx(recorded_s / speed, rel=0.1)


def test_recorder_service_under_the_runtime(tmp_path):
    """The service as the launcher runs it: compose file, status, SIGTERM finishes the file with its summary."""
    from mcap.reader import make_reader

    from umi_core.record import read_messages

    port = free_port()
    compose = tmp_path / "rec.yaml"
    compose.write_text(f"""
name: rectest
robot: go2
network:
  hosts:
    local:
      mode: peer
      connect: [tcp/127.0.0.1:{port}]
services:
  recorder:
    host: local
    run: umi_core.record:RecorderService
    params:
      output: {tmp_path}/svc-{{time}}.mcap
      streams: [joints/state, ee/trajectory, svc/status]
      flush_interval_s: 0.2
""")
    pub = start_publisher(port, 0)
    svc = Proc([sys.executable, "-m", "umi_core.run", str(compose), "recorder"])
    try:
        pub.expect("matched")

        def recorded() -> int:
            files = list(tmp_path.glob("svc-*.mcap"))
            return sum(1 for r in read_messages(files[0]) if r.topic.endswith("joints/state")) if files else 0

        wait_for(lambda: recorded() >= 100, 10.0, "joint states in the service's file")
        time.sleep(1.2)  # long enough for a 1 Hz status with metrics to be recorded as well
        svc.p.send_signal(signal.SIGTERM)
        assert svc.p.wait(timeout=10) == 0, svc.stderr
    finally:
        svc.kill()
        pub.kill()
    (path,) = tmp_path.glob("svc-*.mcap")
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None, "a stopped service finishes the file"
    topics = {c.topic for c in summary.channels.values()}
    assert {"umi/go2/joints/state", "umi/go2/svc/recorder/status"} <= topics
    statuses = [r.message for r in read_messages(path) if r.topic == "umi/go2/svc/recorder/status"]
    assert any(s.metrics.get("messages", 0) > 0 for s in statuses)


def test_unknown_stream_is_refused(tmp_path):
    from pydantic import ValidationError

    from umi_core.compose import ComposeError, load
    from umi_core.record import RecorderService

    with pytest.raises(ValidationError, match="unknown stream 'nope'"):
        RecorderService.Config(output="x.mcap", streams=["joints/state", "nope"])
    assert RecorderService.Config(output="x.mcap", streams=["joints/state", "umi/**"]).streams[1] == "umi/**"

    compose = tmp_path / "bad.yaml"
    compose.write_text("""
name: bad
robot: go2
network:
  hosts:
    local: {mode: peer}
services:
  recorder:
    host: local
    run: umi_core.record:RecorderService
    params: {output: x.mcap, streams: [joints/state, nope]}
""")
    with pytest.raises(ComposeError) as exc_info:
        load(compose)
    assert "services.recorder.params.streams: unknown stream 'nope'" in str(exc_info.value)

    # The CLI refuses before joining the bus: no router is needed to see the error.
    out = tmp_path / "never.mcap"
    for keys, sentence in (("nope", "unknown stream 'nope'"), ("umi//x", "not a valid Zenoh key expression")):
        res = run_cli("record", "-o", str(out), "--keys", keys, "--connect", "tcp/127.0.0.1:1")
        assert res.returncode == 2, res.stderr
        assert sentence in " ".join(res.stderr.split())
    assert not out.exists()
    res = run_cli("replay", str(tmp_path / "missing.mcap"), "--connect", "tcp/127.0.0.1:1")
    assert res.returncode == 2 and "does not exist" in " ".join(res.stderr.split())
    not_mcap = tmp_path / "run.npz"
    not_mcap.write_bytes(b"PK\x03\x04 a zip, not a recording")
    res = run_cli("replay", str(not_mcap), "--connect", "tcp/127.0.0.1:1")
    assert res.returncode == 2 and "is not an MCAP file" in " ".join(res.stderr.split()), res.stderr


def test_a_missing_compression_package_records_uncompressed(tmp_path, monkeypatch, caplog):
    """mcap imports zstandard optionally; without it (the GPU bundle installs mcap with --no-deps) the recorder
    still records, in uncompressed chunks, and says which package would compress them."""
    import mcap.writer
    from mcap.reader import make_reader

    from umi_core import msgs
    from umi_core.bus import Bus, zenoh_config
    from umi_core.record import Recorder, read_messages

    monkeypatch.setattr(mcap.writer, "zstandard", None)
    bus = Bus(zenoh_config(mode="peer", listen=[f"tcp/127.0.0.1:{free_port()}"]), robot="go2", source="test")
    try:
        recorder = Recorder(bus, tmp_path / "plain.mcap", ["joints/state"])
        with caplog.at_level("WARNING", logger="umi_core.record"):
            path = recorder.start()
        assert "pip install zstandard" in caplog.text
        joints = bus.publisher("joints/state")
        for k in range(1, 6):
            joints.publish(msgs.JointState(position_rad=joint_values(k)))
        wait_for(lambda: recorder.stats().messages == 5, 5.0, "the recorder to receive the five joint states")
        recorder.stop()
    finally:
        bus.close()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.chunk_indexes
    assert {c.compression for c in summary.chunk_indexes} == {""}, "uncompressed chunks"
    assert [list(r.message.position_rad) for r in read_messages(path)] == [joint_values(k) for k in range(1, 6)]
