"""The launcher end to end: real processes (`umi up/down/status/demo`), a real embedded router on loopback.

Each test writes its own compose file with a free port and its own state dir, runs the services of
tests/svc_fixtures.py and polls (with generous timeouts: the machine may be small and busy) for what it
expects.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import yaml
from helpers import REPO_ROOT, UMI_CLI, fixtures_pythonpath, free_port, wait_for

from umi_core import launcher
from umi_core.launcher import pid_alive

POLL_TIMEOUT_S, POLL_PERIOD_S = 30.0, 0.1  # helpers.wait_for: `umi status` is a subprocess per poll


def write_compose(directory: Path, name: str, services: dict, *, router: bool = True) -> Path:
    port = free_port()
    doc = {
        "name": name,
        "robot": f"r-{name}",
        "network": {
            "hosts": {
                "local": {"mode": "peer", "connect": [f"tcp/127.0.0.1:{port}"], "listen": ["tcp/127.0.0.1:0"]}
            },
        },
        "services": {n: {"host": "local", **s} for n, s in services.items()},
    }
    if router:
        doc["network"]["router"] = {"host": "local", "listen": [f"tcp/127.0.0.1:{port}"]}
    path = directory / f"{name}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


TWO_TICKERS = {
    "alpha": {"run": "svc_fixtures:Ticker"},
    "beta": {"run": "svc_fixtures:Ticker", "params": {"rate_hz": 20}, "restart": {"backoff_s": 0.2}},
}


@pytest.fixture
def env(tmp_path, monkeypatch):
    """Environment of the `umi` subprocesses (and of this process, for launcher calls); stops leftovers."""
    monkeypatch.setenv(launcher.STATE_DIR_ENV, str(tmp_path / "state"))
    monkeypatch.setenv("PYTHONPATH", fixtures_pythonpath())
    for var in ("UMI_COMPOSE", "UMI_CONNECT", "UMI_NETEM", "NO_COLOR"):
        monkeypatch.delenv(var, raising=False)
    yield dict(os.environ)
    launcher.down()  # whatever a failed test left running


def umi(*args: str, env: dict, timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*UMI_CLI, *map(str, args)], env=env, capture_output=True, text=True, timeout=timeout_s, check=False
    )


def status_rows(compose: Path, env: dict) -> list[dict]:
    result = umi("status", "--compose", compose, "--json", env=env)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


def healthy(rows: list[dict], targets_hz: dict[str, float]) -> dict[str, dict] | None:
    """The rows by service if every named service is RUNNING at roughly its target rate (coarse bounds)."""
    by_name = {r["service"]: r for r in rows}
    for name, target_hz in targets_hz.items():
        r = by_name.get(name)
        if r is None or r["state"] != "RUNNING" or r["target_rate_hz"] != target_hz:
            return None
        if not 0.5 * target_hz <= r["loop_rate_hz"] <= 1.5 * target_hz:
            return None
    return by_name


def child_pids(name: str) -> dict[str, int]:
    state = launcher.read_state(name)
    assert state is not None, f"no state file for {name}"
    return {c["name"]: c["pid"] for c in state["children"]}


def leftovers(compose: Path) -> list[int]:
    """Live processes of a composition (services name the compose file, the router its listen endpoint)."""
    doc = yaml.safe_load(compose.read_text())
    router = doc["network"].get("router")
    needles = [str(compose)] + ([f"--listen {e}" for e in router["listen"]] if router else [])
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and int(entry.name) != os.getpid():
            try:
                cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if any(n in cmdline for n in needles) and pid_alive(int(entry.name)):
                pids.append(int(entry.name))
    return pids


class LineReader:
    """Collects a process's stdout lines in a thread, so a test can wait for one without blocking forever."""

    def __init__(self, proc: subprocess.Popen):
        self.lines: list[str] = []
        self._cv = threading.Condition()
        self._thread = threading.Thread(target=self._run, args=(proc.stdout,), daemon=True)
        self._thread.start()

    def _run(self, stream) -> None:
        for line in stream:
            with self._cv:
                self.lines.append(line.rstrip("\n"))
                self._cv.notify_all()

    def wait_line(self, pattern: str, timeout_s: float = POLL_TIMEOUT_S) -> str:
        regex = re.compile(pattern)
        with self._cv:
            found = self._cv.wait_for(
                lambda: next((ln for ln in self.lines if regex.search(ln)), None), timeout_s
            )
        if not found:
            pytest.fail(
                f"no output line matched {pattern!r} within {timeout_s:g} s; got:\n" + "\n".join(self.lines)
            )
        return found

    def text(self) -> str:
        self._thread.join(timeout=5.0)
        return "\n".join(self.lines)


def test_up_detached_status_restart_down(tmp_path, env):
    compose = write_compose(tmp_path, "lifecycle", TWO_TICKERS)
    result = umi("up", "-d", compose, env=env)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "umi down lifecycle" in result.stdout
    state = launcher.read_state("lifecycle")
    supervisor_pid = state["supervisor_pid"]
    pids = child_pids("lifecycle")
    assert list(pids) == ["router", "alpha", "beta"]  # the router first

    rows = wait_for(
        lambda: healthy(status_rows(compose, env), {"alpha": 50.0, "beta": 20.0}),
        POLL_TIMEOUT_S, POLL_PERIOD_S, what="alpha and beta RUNNING near their target rates in `umi status --json`",
    )
    assert rows["alpha"]["pid"] == pids["alpha"] and rows["beta"]["pid"] == pids["beta"]
    assert rows["alpha"]["robot"] == "r-lifecycle" and rows["alpha"]["host"] == "local"

    logs = launcher.composition_dir("lifecycle") / "logs"
    supervisor_log = launcher.composition_dir("lifecycle") / "supervisor.log"
    wait_for(lambda: "ticker alpha up" in (logs / "alpha.log").read_text(), POLL_TIMEOUT_S, POLL_PERIOD_S,
             what="alpha's log file")
    assert "listening on" in (logs / "router.log").read_text()
    # Every child line in the supervisor's output carries the child's name, padded to the longest name.
    assert re.search(r"^alpha  \| .*ticker alpha up", supervisor_log.read_text(), re.MULTILINE)
    assert re.search(r"^router \| .*listening on", supervisor_log.read_text(), re.MULTILINE)

    # kill -9 one service: the supervisor brings it back (a new pid, live again) and says so.
    os.kill(pids["beta"], signal.SIGKILL)
    new_beta = wait_for(
        lambda: (p := child_pids("lifecycle")["beta"]) != pids["beta"] and p, POLL_TIMEOUT_S, POLL_PERIOD_S,
        what="a new pid for beta",
    )
    rows = wait_for(
        lambda: (
            (r := healthy(status_rows(compose, env), {"alpha": 50.0, "beta": 20.0}))
            and r["beta"]["pid"] == new_beta
            and r
        ),
        POLL_TIMEOUT_S, POLL_PERIOD_S, what="the restarted beta in `umi status`",
    )
    assert rows["alpha"]["pid"] == pids["alpha"]  # the others are left alone
    restart_line = f"beta (pid {pids['beta']}) was killed by SIGKILL"
    assert restart_line in supervisor_log.read_text() and "restarting in 0.20 s" in supervisor_log.read_text()
    assert restart_line in (logs / "beta.log").read_text()
    assert launcher.read_state("lifecycle")["children"][2]["restarts"] == 1

    result = umi("down", "lifecycle", env=env)
    assert result.returncode == 0, result.stderr
    assert f"supervisor pid {supervisor_pid}" in result.stdout
    for pid in [supervisor_pid, pids["router"], pids["alpha"], new_beta]:
        assert not pid_alive(pid), f"pid {pid} still runs after `umi down`"
    assert launcher.read_state("lifecycle") is None
    assert leftovers(compose) == []
    # Nothing left to stop.
    assert "nothing is running" in umi("down", env=env).stdout


def test_foreground_ctrl_c_stops_children_in_reverse_order(tmp_path, env):
    services = {**TWO_TICKERS, "alpha": {**TWO_TICKERS["alpha"], "env": {"FIXTURE_GREETING": "hello"}}}
    compose = write_compose(tmp_path, "fg", services)
    # Its own session, like a shell's foreground job: a "terminal Ctrl-C" is SIGINT to that whole group.
    proc = subprocess.Popen(
        [*UMI_CLI, "up", str(compose), "--netem", "umi/*/joints/command delay=1ms"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        out = LineReader(proc)
        line = out.wait_line(r"^alpha  \| .*ticker alpha up")
        assert "'UMI_HOST': 'local'" in line and "'FIXTURE_GREETING': 'hello'" in line
        assert "'UMI_NETEM': 'umi/*/joints/command delay=1ms'" in line
        out.wait_line(r"^beta   \| .*ticker beta up")
        out.wait_line(r"^umi    \| started router, alpha, beta")
        pids = child_pids("fg")
        os.killpg(proc.pid, signal.SIGINT)
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    text = out.text()
    # The children are not in the terminal's process group: they got SIGTERM from the supervisor, not SIGINT.
    assert "alpha: received SIGTERM" in text and "received SIGINT" not in text.replace(
        "umi    | received SIGINT", ""
    )
    order = [
        text.index(s) for s in ("beta: received SIGTERM", "alpha: received SIGTERM", "umi.router: received")
    ]
    assert order == sorted(order), text
    for pid in pids.values():
        assert not pid_alive(pid)
    assert launcher.read_state("fg") is None


def test_sigkill_of_the_supervisor_takes_its_children_down(tmp_path, env):
    compose = write_compose(tmp_path, "orphans", TWO_TICKERS)
    assert umi("up", "-d", compose, env=env).returncode == 0
    supervisor_pid = launcher.read_state("orphans")["supervisor_pid"]
    pids = child_pids("orphans")
    assert all(pid_alive(p) for p in pids.values())
    os.kill(supervisor_pid, signal.SIGKILL)
    wait_for(
        lambda: not any(pid_alive(p) for p in pids.values()),
        15.0, POLL_PERIOD_S, what="the children to die with their supervisor",
    )
    assert leftovers(compose) == []
    # `umi down` notices the supervisor is gone and clears the stale state.
    result = umi("down", "orphans", env=env)
    assert result.returncode == 0 and "was gone" in result.stdout
    assert launcher.read_state("orphans") is None


def test_config_error_is_not_restarted_and_crashes_back_off_then_give_up(tmp_path, env):
    compose = write_compose(
        tmp_path,
        "failing",
        {
            "bad": {"run": "svc_fixtures:BadSetup", "restart": "always"},
            "crashy": {
                "run": "svc_fixtures:Crasher",
                "params": {"crash_after_s": 0.2},
                "restart": {"policy": "on-failure", "max_restarts": 2, "backoff_s": 0.1},
            },
        },
    )
    # Every service ends for good, so the foreground supervisor ends by itself, with a failure.
    result = umi("up", compose, env=env, timeout_s=90.0)
    assert result.returncode == 1, result.stdout + result.stderr
    out = result.stdout
    assert re.search(
        r"bad \(pid \d+\) exited with code 78 .*a configuration error, not restarted: "
        r"services\.bad\.params: the device this fixture needs does not exist",
        out,
    ), out
    logs = launcher.composition_dir("failing") / "logs"
    assert (logs / "bad.log").read_text().count("--- umi: started pid") == 1
    assert "restarting in 0.10 s (restart 1 of at most 2 in a row)" in out
    assert "restarting in 0.20 s (restart 2 of at most 2 in a row)" in out  # the backoff doubles
    assert "giving up after 2 restarts in a row (services.crashy.restart.max_restarts = 2)" in out
    assert (logs / "crashy.log").read_text().count("--- umi: started pid") == 3
    assert "RuntimeError: crashy crashes on purpose" in out
    assert launcher.read_state("failing") is None
    assert leftovers(compose) == []


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            lambda d: d["services"]["alpha"].update(restart="sometimes"),
            r"services\.alpha\.restart\.policy: Input should be 'no', 'on-failure' or 'always'",
        ),
        (lambda d: d.pop("robot"), r"robot is missing"),
        (
            lambda d: d["services"]["alpha"].update(host="elsewhere"),
            r"services\.alpha\.host 'elsewhere' is not one of network\.hosts \(local\)",
        ),
        (
            lambda d: d["services"]["alpha"].update(params={"rate_hz": 50, "colour": "red"}),
            r"services\.alpha\.params\.colour is not a known field",
        ),
    ],
    ids=["restart-policy", "missing-robot", "unknown-host", "unknown-param"],
)
def test_malformed_compose_is_one_error_and_starts_nothing(tmp_path, env, edit, message):
    compose = write_compose(tmp_path, "broken", TWO_TICKERS)
    doc = yaml.safe_load(compose.read_text())
    edit(doc)
    compose.write_text(yaml.safe_dump(doc))
    result = umi("up", "-d", compose, env=env)
    assert result.returncode == 2
    error = " ".join(result.stderr.split())  # the console wraps long lines
    assert re.search(message, error), error
    assert error.startswith("error:") and error.count("error:") == 1
    assert not launcher.composition_dir("broken").exists()
    assert leftovers(compose) == []


def test_demo_runs_a_composition_and_stops_it(tmp_path, env):
    compose = write_compose(tmp_path, "demo", TWO_TICKERS)
    result = umi("demo", compose, "--duration", "1", "--json", env=env, timeout_s=90.0)
    assert result.returncode == 0, result.stdout + result.stderr
    report = json.loads(result.stdout)
    assert report["ok"] and report["crashed"] == [] and report["missing_at_start"] == []
    assert {r["service"] for r in report["status_start"]} == {"alpha", "beta"}
    assert {r["service"] for r in report["status_end"]} == {"alpha", "beta"}
    stopped = report["stopped"][0]
    assert [c["name"] for c in stopped["stopped"]] == ["router", "alpha", "beta"]
    for c in stopped["stopped"]:
        assert not pid_alive(c["pid"])
    assert launcher.read_state("demo") is None
    assert leftovers(compose) == []


def test_demo_without_a_compose_file_is_the_checkouts_sim_composition(tmp_path, env):
    """`umi demo [--json]` is `make demo`: with no argument it takes this checkout's compose/sim.yaml, also from
    another folder (an override naming no service of it stops it at loading, before anything starts)."""
    r = subprocess.run([*UMI_CLI, "demo", "--set", "nosuch.x=1", "--json"], capture_output=True, text=True, timeout=60,
                       env=env, cwd=tmp_path)
    sim_yaml = REPO_ROOT / "compose" / "sim.yaml"
    assert r.returncode == 2 and f"{sim_yaml} has no such service" in r.stderr, r.stderr


def test_router_port_in_use_is_one_error_and_starts_nothing(tmp_path, env):
    compose = write_compose(tmp_path, "busy", TWO_TICKERS)
    endpoint = yaml.safe_load(compose.read_text())["network"]["router"]["listen"][0]
    with socket.socket() as squatter:
        squatter.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        squatter.bind(("127.0.0.1", int(endpoint.rpartition(":")[2])))
        squatter.listen()
        result = umi("up", "-d", compose, env=env)
    assert result.returncode == 1
    error = " ".join(result.stderr.split())
    assert (
        f"the router of busy cannot listen on {endpoint} (network.router.listen): the port is in use" in error
    )
    assert launcher.read_state("busy") is None
    assert leftovers(compose) == []


def test_the_cli_loads_without_torch():
    """Every `umi` command (`umi policy use` mid-episode, `umi status`) registers all groups; none of them may import
    torch at load: it costs ~1.6 s of CPU per call, taken from the services on a 2-core robot computer (a swap test
    lost its simulator's joint states that way). Commands that need torch import it when they run."""
    code = ("import sys\nfrom umi_core.cli import main\nsys.argv = ['umi', 'policy', 'use', '--help']\n"
            "try:\n    main()\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'torch')[:3])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout[-500:]
