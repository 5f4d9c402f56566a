"""The launcher: ``umi up`` / ``umi down`` / ``umi status``, like ``docker compose`` for our services.

``up`` starts a supervisor for one host of a compose file (every host when none is named: everything on this
machine, as in compose/sim.yaml). The supervisor runs, each as its own OS process:

- the embedded Zenoh router (child "router", ``python -m umi_core.router``) when ``network.router.host`` is
  one of the hosts it runs, first, and waits until its TCP port accepts connections;
- then every service of those hosts, ``python -m umi_core.run COMPOSE NAME [--set ...]``.

Children get their own session (a Ctrl-C in the terminal reaches only the supervisor, which then stops them in
reverse start order: SIGTERM, up to 5 s, SIGKILL) and the parent-death signal SIGTERM (they die with a
supervisor that is SIGKILLed: no orphans). Their output is printed prefixed with the child's name and appended
to ``<state dir>/<composition>/logs/<child>.log``; the state dir is ``$UMI_STATE_DIR`` or ``~/.cache/umi``.
Children are restarted per ``services.X.restart`` except after exit code 78 (a configuration error: restarting
would not help). ``<state dir>/<composition>/supervisor.json`` tells ``down`` (and people) who runs what.

The supervisor ends when it is signalled (SIGINT, SIGTERM, SIGHUP: exit 0) or when every service of its hosts
has stopped for good (exit 0 if all of them exited cleanly, else 1); a router-only host runs until signalled.
"""

from __future__ import annotations

import argparse
import collections
import ctypes
import errno
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, TextIO

from google.protobuf.message import DecodeError

from umi_core.compose import Compose, ComposeError, RestartSpec, load, service_config
from umi_core.netem import ENV_VAR as NETEM_ENV_VAR
from umi_core.netem import parse_rules
from umi_core.signals import StopSignals

EXIT_CONFIG = 78  # a child exiting with this is never restarted (umi_core.run / umi_core.router)
STATE_DIR_ENV = "UMI_STATE_DIR"
ROUTER = "router"

STOP_GRACE_S = 5.0  # per child: SIGTERM, then SIGKILL after this long
ROUTER_READY_TIMEOUT_S = 5.0
DETACH_START_TIMEOUT_S = 60.0
POLL_PERIOD_S = 0.1
# The router is infrastructure: always brought back, with the default backoff.
ROUTER_RESTART = RestartSpec(policy="always")

_COLOURS = ["36", "33", "32", "35", "34", "96", "93", "92", "95", "94"]


class LaunchError(Exception):
    """A problem for the user: the message is one sentence as it is; ``exit_code`` what the CLI returns."""

    def __init__(self, message: str, exit_code: int = 2):
        super().__init__(message)
        self.exit_code = exit_code


# --- paths and processes ------------------------------------------------------------------------------------


def state_dir() -> Path:
    return Path(os.environ.get(STATE_DIR_ENV) or Path.home() / ".cache" / "umi")


def composition_dir(name: str) -> Path:
    return state_dir() / name


def state_file(name: str) -> Path:
    return composition_dir(name) / "supervisor.json"


def pid_alive(pid: int | None) -> bool:
    """True if ``pid`` runs; a zombie (exited, not yet reaped by its parent) counts as gone."""
    if not pid or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    # Field 3, after the parenthesised command name (which may itself contain spaces or parentheses).
    return stat[stat.rfind(")") + 2 :][:1] not in ("Z", "X", "")


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def _is_ours(pid: int, marker: str) -> bool:
    """Guards against a recycled pid: only signal a process whose command line is one of ours."""
    return pid_alive(pid) and marker in _cmdline(pid)


def terminate_child(proc: subprocess.Popen, timeout_s: float = 15.0) -> str:
    """Stop a service process started by hand (tests, benches): SIGTERM (its clean stop), SIGKILL if it is not
    gone after ``timeout_s``. Returns what it printed (stdout and stderr, where they were piped)."""
    if proc.poll() is None:
        proc.terminate()
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
    return (out or "") + (err or "")


def read_state(name: str) -> dict[str, Any] | None:
    try:
        return json.loads(state_file(name).read_text())
    except (OSError, ValueError):
        return None


def child_pid(name: str, service: str) -> int | None:
    """The process id of ``service`` in the running composition ``name`` (None if there is no such child)."""
    state = read_state(name) or {}
    return next((c["pid"] for c in state.get("children", []) if c["name"] == service), None)


def exited_children(name: str) -> list[dict[str, Any]] | None:
    """The children of composition ``name`` its supervisor saw exit (restarted or not), from its state file;
    None when the supervisor itself is gone."""
    state = read_state(name)
    if state is None or not pid_alive(state["supervisor_pid"]):
        return None
    return [c for c in state["children"] if c["restarts"] or c["status"] != "running"]


def running_compositions() -> list[dict[str, Any]]:
    """State of every composition with a state file in this state dir (live supervisor or not)."""
    root = state_dir()
    states = []
    for path in sorted(root.glob("*/supervisor.json")) if root.is_dir() else []:
        state = read_state(path.parent.name)
        if state is not None:
            states.append(state)
    return states


def _supervisor_alive(state: dict[str, Any]) -> bool:
    return _is_ours(int(state.get("supervisor_pid") or 0), "umi")


# PR_SET_PDEATHSIG: the kernel sends the child this signal when the thread that forked it ends. The function
# is looked up here, before any fork: the forked child (of a threaded parent) must not dlopen or import.
_PR_SET_PDEATHSIG = 1
try:
    _prctl = ctypes.CDLL(None, use_errno=True).prctl
    _prctl.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
except (
    OSError,
    AttributeError,
):  # not Linux: children are still stopped by the supervisor, just not on SIGKILL
    _prctl = None


def _die_with_parent(parent_pid: int):
    def preexec() -> None:
        if _prctl is not None:
            _prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        if os.getppid() != parent_pid:  # the supervisor died between fork and prctl
            os._exit(1)

    return preexec


def _signal_group(pid: int, sig: int) -> None:
    # A child leads its own process group: signal the group so that what it spawned stops with it.
    try:
        os.killpg(pid, sig)
    except (ProcessLookupError, PermissionError):
        try:
            os.kill(pid, sig)
        except (ProcessLookupError, PermissionError):
            pass


def _tcp_address(endpoint: str) -> tuple[str, int] | None:
    """``tcp/0.0.0.0:7447`` -> ("0.0.0.0", 7447); None for other protocols or port 0."""
    proto, _, rest = endpoint.partition("/")
    if proto != "tcp":
        return None
    address = rest.split("#", 1)[0].split("?", 1)[0]
    host, _, port = address.rpartition(":")
    host = host.strip("[]") or "0.0.0.0"
    return (host, int(port)) if port.isdigit() and int(port) > 0 else None


def _tcp_targets(endpoints: list[str]) -> list[tuple[str, int]]:
    """Where to check that the listeners of ``endpoints`` accept connections (wildcard address: loopback)."""
    targets = []
    for endpoint in endpoints:
        address = _tcp_address(endpoint)
        if address is not None:
            host, port = address
            targets.append(({"0.0.0.0": "127.0.0.1", "::": "::1"}.get(host, host), port))
    return targets


def _accepts(host: str, port: int, timeout_s: float = 0.2) -> bool:
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


def _bind_problem(host: str, port: int) -> str | None:
    """Why a listener could not bind ``host:port`` now (None: it could). Binding, unlike connecting, only ever
    tests this machine, and tells a port in use from an address that is not this machine's."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the router: TIME_WAIT leftovers are fine
        try:
            s.bind((host, port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                return "the port is in use; stop what listens there (`umi down`?) or choose another port"
            return f"{exc.strerror or exc} (is {host} an address of this machine?)"
    return None


def _describe_exit(code: int) -> str:
    if code < 0:
        try:
            return f"was killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"was killed by signal {-code}"
    return f"exited with code {code}"


def _write_json_atomic(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    os.replace(tmp, path)


# --- the supervisor -----------------------------------------------------------------------------------------


@dataclass
class ChildSpec:
    name: str
    argv: list[str]
    env: dict[str, str]
    restart: RestartSpec
    ready_endpoints: list[str] = field(default_factory=list)  # router: wait until these accept connections


@dataclass
class Child:
    spec: ChildSpec
    log_path: Path
    colour: str
    proc: subprocess.Popen | None = None
    reader: threading.Thread | None = None
    started_mono_s: float = 0.0
    # running | restarting | exited | failed | config-error | gave-up | stopped
    status: str = "starting"
    restarts_in_a_row: int = 0
    restarts_total: int = 0
    next_start_mono_s: float | None = None
    exit_code: int | None = None
    last_lines: collections.deque = field(default_factory=lambda: collections.deque(maxlen=20))
    last_error: str = ""
    log_lock: threading.Lock = field(default_factory=threading.Lock)

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    @property
    def finished(self) -> bool:
        """Stopped for good: no restart will come."""
        return self.status in ("exited", "failed", "config-error", "gave-up", "stopped")


class Supervisor:
    """Runs the children of one composition (one host, or all) in the calling thread until stopped.

    Children are forked only from the thread that calls :meth:`run`, which lives as long as they do: the
    parent-death signal fires when the *forking thread* ends, not only the process.
    """

    def __init__(
        self,
        compose: Compose,
        host: str | None,
        overrides: list[str],
        netem_specs: list[str],
        out: TextIO | None = None,
    ):
        if compose.path is None:
            raise ValueError("the compose must come from compose.load() (its path is given to the children)")
        self.compose = compose
        self.host = host
        self.compose_path = compose.path.resolve()
        self.out = out or sys.stdout
        self.dir = composition_dir(compose.name)
        self.logs_dir = self.dir / "logs"
        self.state_path = state_file(compose.name)
        self._print_lock = threading.Lock()
        self._stop = threading.Event()
        self._signals = 0
        self._stop_signal: str | None = None
        self._colour = self.out.isatty() and not os.environ.get("NO_COLOR")
        specs = self._child_specs(overrides, netem_specs)
        self._width = max([len(s.name) for s in specs] + [3])
        self.children = [
            Child(s, self.logs_dir / f"{s.name}.log", _COLOURS[i % len(_COLOURS)])
            for i, s in enumerate(specs)
        ]
        self.started = False

    # --- set-up ---------------------------------------------------------------------------------------------
    def _hosts(self) -> list[str]:
        return [self.host] if self.host else list(self.compose.network.hosts)

    def _child_specs(self, overrides: list[str], netem_specs: list[str]) -> list[ChildSpec]:
        # Rules of the compose file are applied by the children themselves; these are the extra ones of the
        # command line (after any the supervisor itself got in $UMI_NETEM).
        netem = "; ".join(s for s in [os.environ.get(NETEM_ENV_VAR, ""), *netem_specs] if s.strip())
        base_env = {**os.environ, "PYTHONUNBUFFERED": "1", NETEM_ENV_VAR: netem}
        specs = []
        router = self.compose.network.router
        if router is not None and router.host in self._hosts():
            argv = [sys.executable, "-m", "umi_core.router"]
            for endpoint in router.listen:
                argv += ["--listen", endpoint]
            specs.append(
                ChildSpec(
                    ROUTER,
                    argv,
                    {**base_env, "UMI_HOST": router.host},
                    ROUTER_RESTART,
                    ready_endpoints=router.listen,
                )
            )
        for name, svc in self.compose.services.items():
            if svc.host not in self._hosts():
                continue
            argv = [sys.executable, "-m", "umi_core.run", str(self.compose_path), name]
            for item in overrides:
                if item.partition(".")[0] == name:
                    argv += ["--set", item]
            specs.append(ChildSpec(name, argv, {**base_env, "UMI_HOST": svc.host, **svc.env}, svc.restart))
        return specs

    # --- output ---------------------------------------------------------------------------------------------
    def _emit(self, name: str, line: str, colour: str = "1") -> None:
        prefix = f"{name:<{self._width}} | "
        if self._colour:
            prefix = f"\033[{colour}m{prefix}\033[0m"
        with self._print_lock:
            try:
                self.out.write(prefix + line + "\n")
                self.out.flush()
            except (OSError, ValueError):  # a closed terminal must not take the supervisor down
                pass

    def say(self, text: str, child: Child | None = None) -> None:
        """A supervisor message (prefixed "umi"); about a child, it also goes into that child's log file."""
        self._emit("umi", text)
        if child is not None:
            self._log_line(child, f"--- umi: {text}")

    def _log_line(self, child: Child, line: str) -> None:
        with child.log_lock, child.log_path.open("a") as f:
            f.write(line + "\n")

    def _pump(self, child: Child, stream) -> None:
        with child.log_path.open("a") as log_file:
            for raw in iter(stream.readline, b""):
                line = raw.decode(errors="replace").rstrip("\r\n")
                child.last_lines.append(line)
                if line.startswith("error:"):
                    child.last_error = line
                with child.log_lock:
                    log_file.write(line + "\n")
                    log_file.flush()
                self._emit(child.name, line, child.colour)
        stream.close()

    # --- state file -----------------------------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        return {
            "name": self.compose.name,
            "compose": str(self.compose_path),
            "host": self.host,
            "supervisor_pid": os.getpid(),
            "started": self.started,
            "logs": str(self.logs_dir),
            "children": [
                {
                    "name": c.name,
                    "pid": c.pid,
                    "status": c.status,
                    "restarts": c.restarts_total,
                    "exit_code": c.exit_code,
                    "log": str(c.log_path),
                }
                for c in self.children
            ],
        }

    def _write_state(self) -> None:
        _write_json_atomic(self.state_path, self.state())

    # --- children -------------------------------------------------------------------------------------------
    def _start(self, child: Child) -> None:
        child.last_error = ""
        child.next_start_mono_s = None
        try:
            proc = subprocess.Popen(
                child.spec.argv,
                env=child.spec.env,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                # Safe with our threads: the hook only calls a prctl looked up before any fork, then getppid.
                preexec_fn=_die_with_parent(os.getpid()),  # noqa: PLW1509
            )
        except OSError as exc:
            child.proc = None
            child.status = "failed"
            self.say(f"cannot start {child.name}: {exc}", child)
            return
        child.proc = proc
        child.started_mono_s = time.monotonic()
        child.status = "running"
        child.exit_code = None
        attempt = f" (restart {child.restarts_total})" if child.restarts_total else ""
        self._log_line(
            child,
            f"--- umi: started pid {proc.pid}{attempt} at {datetime.now().isoformat(timespec='seconds')}",
        )
        child.reader = threading.Thread(
            target=self._pump, args=(child, proc.stdout), name=f"log-{child.name}", daemon=True
        )
        child.reader.start()
        self._write_state()

    def _wait_router_ready(self, child: Child) -> bool:
        targets = _tcp_targets(child.spec.ready_endpoints)
        deadline = time.monotonic() + ROUTER_READY_TIMEOUT_S
        while time.monotonic() < deadline and not self._stop.is_set():
            if child.proc is None or child.proc.poll() is not None:
                return False
            if all(_accepts(h, p) for h, p in targets):
                return True
            self._stop.wait(0.05)
        return False

    def _collect(self, child: Child) -> None:
        if child.reader is not None:
            child.reader.join(timeout=2.0)  # the last lines, e.g. the error that made it exit

    def _on_exit(self, child: Child, code: int) -> None:
        self._collect(child)
        child.exit_code = code
        ran_s = time.monotonic() - child.started_mono_s
        what = f"{child.name} (pid {child.pid}) {_describe_exit(code)} after {ran_s:.1f} s"
        spec = child.spec.restart
        if ran_s >= spec.stable_after_s:
            child.restarts_in_a_row = 0
        if code == EXIT_CONFIG:
            child.status = "config-error"
            reason = child.last_error.removeprefix("error: ") or (
                child.last_lines[-1] if child.last_lines else "no output"
            )
            self.say(f"{what}: a configuration error, not restarted: {reason}", child)
        elif spec.policy == "no" or (spec.policy == "on-failure" and code == 0):
            child.status = "exited" if code == 0 else "failed"
            self.say(f"{what}; restart policy {spec.policy!r}: left stopped", child)
        elif child.restarts_in_a_row >= spec.max_restarts:
            child.status = "gave-up"
            self.say(
                f"{what}; giving up after {child.restarts_in_a_row} restarts in a row "
                f"(services.{child.name}.restart.max_restarts = {spec.max_restarts})",
                child,
            )
        else:
            delay_s = min(spec.backoff_s * 2**child.restarts_in_a_row, spec.backoff_max_s)
            child.restarts_in_a_row += 1
            child.restarts_total += 1
            child.status = "restarting"
            child.next_start_mono_s = time.monotonic() + delay_s
            self.say(
                f"{what}; restarting in {delay_s:.2f} s "
                f"(restart {child.restarts_in_a_row} of at most {spec.max_restarts} in a row)",
                child,
            )
        self._write_state()

    def _stop_child(self, child: Child) -> None:
        proc = child.proc
        if proc is None or proc.poll() is not None:
            if child.status in ("restarting", "starting"):
                child.status = "stopped"
            return
        sig = signal.SIGTERM
        _signal_group(proc.pid, sig)
        deadline = time.monotonic() + STOP_GRACE_S
        while proc.poll() is None and time.monotonic() < deadline and self._signals < 2:
            try:
                proc.wait(timeout=POLL_PERIOD_S)
            except subprocess.TimeoutExpired:
                pass
        if proc.poll() is None:
            why = "a second signal" if self._signals >= 2 else f"no exit within {STOP_GRACE_S:g} s of SIGTERM"
            self.say(f"killing {child.name} (pid {proc.pid}): {why}", child)
            _signal_group(proc.pid, signal.SIGKILL)
            proc.wait()
        self._collect(child)
        child.exit_code = proc.returncode
        child.status = "stopped"
        self._log_line(child, f"--- umi: stopped, {_describe_exit(proc.returncode)}")

    def request_stop(self, signum: int | None = None) -> None:
        """Stop everything (what SIGINT/SIGTERM/SIGHUP do); a second request kills what is still stopping."""
        if self._signals == 0 and signum is not None:
            self._stop_signal = signal.Signals(signum).name
        self._signals += 1
        self._stop.set()

    def _install_signal_handlers(self) -> StopSignals | None:
        if threading.current_thread() is not threading.main_thread():
            return None  # the caller stops us with request_stop()
        # request_stop runs on a thread of its own, not in the handler: see umi_core.signals.
        return StopSignals(self.request_stop, (signal.SIGINT, signal.SIGTERM, signal.SIGHUP))

    # --- main loop ------------------------------------------------------------------------------------------
    def run(self) -> int:
        """Start everything, supervise until stopped; returns the exit code of ``umi up``."""
        self.logs_dir.mkdir(parents=True, exist_ok=True)
        signals = self._install_signal_handlers()
        self._write_state()
        hosts = ", ".join(self._hosts())
        self.say(
            f"composition {self.compose.name} ({self.compose_path}) on {hosts}: "
            f"supervisor pid {os.getpid()}, "
            f"logs in {self.logs_dir}"
        )
        code = 0
        try:
            for child in self.children:
                if self._stop.is_set():
                    break
                self._start(child)
                if (
                    child.spec.ready_endpoints
                    and child.proc is not None
                    and not self._wait_router_ready(child)
                ):
                    if self._stop.is_set():
                        break
                    self._collect(child)
                    reason = child.last_error.removeprefix("error: ") or (
                        child.last_lines[-1] if child.last_lines else "no output"
                    )
                    self.say(
                        f"the router did not accept connections on {', '.join(child.spec.ready_endpoints)} "
                        f"within {ROUTER_READY_TIMEOUT_S:g} s: {reason}",
                        child,
                    )
                    return 1
            self.started = True
            self._write_state()
            if not self._stop.is_set():
                self.say(f"started {', '.join(c.name for c in self.children)}")
            code = self._supervise()
        finally:
            if self._stop_signal:
                self.say(f"received {self._stop_signal}: stopping (a second signal kills at once)")
            for child in reversed(self.children):
                self._stop_child(child)
            try:
                self.state_path.unlink()
            except FileNotFoundError:
                pass
            self.say("stopped")
            if signals is not None:
                signals.close()  # only now: a second signal during the stop above kills what is still stopping
        return code

    def _supervise(self) -> int:
        services = [c for c in self.children if c.name != ROUTER]
        while not self._stop.is_set():
            now = time.monotonic()
            for child in self.children:
                if child.status == "running" and child.proc is not None:
                    code = child.proc.poll()
                    if code is not None:
                        self._on_exit(child, code)
                elif (
                    child.status == "restarting"
                    and child.next_start_mono_s is not None
                    and now >= child.next_start_mono_s
                ):
                    self._start(child)
            if services and all(c.finished for c in services):
                failed = [c.name for c in services if c.exit_code not in (0, None) or c.status == "failed"]
                self.say("every service has stopped" + (f" ({', '.join(failed)} failed)" if failed else ""))
                return 1 if failed else 0
            self._stop.wait(POLL_PERIOD_S)
        return 0


# --- up / down / status -------------------------------------------------------------------------------------


def _load_for_host(compose_path: str | Path, host: str | None, overrides: list[str]) -> Compose:
    try:
        compose = load(compose_path, overrides, check_params=False)
        if host is not None and host not in compose.network.hosts:
            raise ComposeError(
                f"--host {host!r} is not one of network.hosts of {compose_path} "
                f"({', '.join(compose.network.hosts)})"
            )
        # Only this host's services: another host's may need packages that are not installed here.
        for name, svc in compose.services.items():
            if host is None or svc.host == host:
                service_config(compose, name)
    except ComposeError as exc:
        raise LaunchError(str(exc)) from None
    router = compose.network.router
    if not compose.services_on(host) and not (router and (host is None or router.host == host)):
        raise LaunchError(
            f"{compose_path} has nothing to run on host {host!r}: no service has this host and the "
            "router runs elsewhere; pass another --host"
        )
    return compose


def _check_can_start(compose: Compose, host: str | None) -> None:
    name = compose.name
    state = read_state(name)
    if state is not None and _supervisor_alive(state):
        raise LaunchError(
            f"composition {name!r} is already running (supervisor pid {state['supervisor_pid']}); "
            f"stop it with `umi down {name}`",
            exit_code=1,
        )
    router = compose.network.router
    if router is not None and (host is None or router.host == host):
        for endpoint in router.listen:
            address = _tcp_address(endpoint)
            if address is not None and (problem := _bind_problem(*address)):
                raise LaunchError(
                    f"the router of {name} cannot listen on {endpoint} (network.router.listen): {problem}",
                    exit_code=1,
                )


def up(
    compose_path: str | Path,
    host: str | None = None,
    overrides: list[str] | None = None,
    netem_specs: list[str] | None = None,
    detach: bool = False,
    *,
    out: TextIO | None = None,
) -> int:
    """Start a composition (one host, or every host when ``host`` is None); returns the exit code.

    In the foreground this supervises until signalled; with ``detach`` it starts the supervisor as a daemon
    and returns once every child has been started (or has failed). Raises LaunchError for a bad compose file,
    host, override or netem spec (nothing is started then) and when the composition is already running.
    """
    overrides = list(overrides or [])
    netem_specs = list(netem_specs or [])
    out = out or sys.stdout
    inherited = [(f"${NETEM_ENV_VAR}", os.environ.get(NETEM_ENV_VAR, ""))]
    for source, spec in inherited + [("--netem", s) for s in netem_specs]:
        try:
            parse_rules(spec)
        except ValueError as exc:
            raise LaunchError(f"{source}: {str(exc).splitlines()[0]}") from None
    compose = _load_for_host(compose_path, host, overrides)
    _check_can_start(compose, host)
    composition_dir(compose.name).mkdir(parents=True, exist_ok=True)
    if not detach:
        return Supervisor(compose, host, overrides, netem_specs, out=out).run()
    return _detach(compose, host, overrides, netem_specs, out)


def _detach(
    compose: Compose, host: str | None, overrides: list[str], netem_specs: list[str], out: TextIO
) -> int:
    assert compose.path is not None
    argv = [sys.executable, "-m", "umi_core.launcher", "up", str(compose.path.resolve())]
    if host:
        argv += ["--host", host]
    for item in overrides:
        argv += ["--set", item]
    for spec in netem_specs:
        argv += ["--netem", spec]
    log_path = composition_dir(compose.name) / "supervisor.log"
    with log_path.open("a") as log_file:
        log_file.write(f"--- umi up -d at {datetime.now().isoformat(timespec='seconds')}\n")
        log_file.flush()
        log_start = log_file.tell()  # what this run writes, for the message if it fails
        daemon = subprocess.Popen(
            argv,
            stdin=subprocess.DEVNULL,
            stdout=log_file,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
    deadline = time.monotonic() + DETACH_START_TIMEOUT_S
    while True:
        state = read_state(compose.name)
        if state and state.get("supervisor_pid") == daemon.pid and state.get("started"):
            break
        code = daemon.poll()
        if code is not None:
            with log_path.open("rb") as f:
                f.seek(log_start)
                tail = f.read().decode(errors="replace").splitlines()[-10:]
            out.write("".join(line + "\n" for line in tail))
            raise LaunchError(
                f"the supervisor of {compose.name} exited while starting (code {code}); "
                f"its log is {log_path}",
                exit_code=1,
            )
        if time.monotonic() > deadline:
            raise LaunchError(
                f"the supervisor of {compose.name} (pid {daemon.pid}) did not start its children "
                f"within {DETACH_START_TIMEOUT_S:g} s; see {log_path}",
                exit_code=1,
            )
        time.sleep(POLL_PERIOD_S)
    children = ", ".join(f"{c['name']} (pid {c['pid']})" for c in state["children"])
    out.write(
        f"started {compose.name}: supervisor pid {daemon.pid}; {children}\n"
        f"logs: {state['logs']}/<service>.log, supervisor: {log_path}\n"
        f"stop with: umi down {compose.name}\n"
    )
    out.flush()
    return 0


def _wait_gone(pids: list[int], timeout_s: float) -> list[int]:
    deadline = time.monotonic() + timeout_s
    alive = [p for p in pids if pid_alive(p)]
    while alive and time.monotonic() < deadline:
        time.sleep(0.05)
        alive = [p for p in alive if pid_alive(p)]
    return alive


def _stop_composition(state: dict[str, Any]) -> dict[str, Any]:
    name = state["name"]
    sup_pid = int(state.get("supervisor_pid") or 0)
    children = [c for c in state.get("children", []) if c.get("pid")]
    live_children = [c for c in children if _is_ours(int(c["pid"]), "umi_core.")]
    result: dict[str, Any] = {
        "name": name,
        "supervisor_pid": sup_pid,
        "supervisor_was_running": False,
        "stopped": [{"name": c["name"], "pid": c["pid"]} for c in live_children],
    }
    if _supervisor_alive(state):
        result["supervisor_was_running"] = True
        os.kill(sup_pid, signal.SIGTERM)
        # The supervisor stops its children one by one, each within STOP_GRACE_S.
        if _wait_gone([sup_pid], STOP_GRACE_S * (len(children) + 1) + 2.0):
            os.kill(sup_pid, signal.SIGKILL)  # its children get SIGTERM from the parent-death signal
            _wait_gone([sup_pid], 2.0)
    # Whatever is left: children of a supervisor that was SIGKILLed (or did not manage to stop them).
    left = [c for c in live_children if _is_ours(int(c["pid"]), "umi_core.")]
    for c in left:
        _signal_group(int(c["pid"]), signal.SIGTERM)
    for pid in _wait_gone([int(c["pid"]) for c in left], STOP_GRACE_S):
        _signal_group(pid, signal.SIGKILL)
    _wait_gone([int(c["pid"]) for c in left], 2.0)
    try:
        state_file(name).unlink()
    except FileNotFoundError:
        pass
    return result


def _composition_name(name_or_compose_path: str) -> str:
    path = Path(name_or_compose_path)
    if path.suffix in (".yaml", ".yml") or path.is_file():
        try:
            return load(path, check_params=False).name
        except ComposeError as exc:
            raise LaunchError(str(exc)) from None
    return name_or_compose_path


def down(name_or_compose_path: str | Path | None = None, all: bool = False) -> list[dict[str, Any]]:
    """Stop one composition (by name or compose file) or, with no argument or ``all``, every one of this
    state dir. Returns one entry per composition: its name, supervisor pid, whether it was running, and what
    was stopped."""
    if name_or_compose_path is not None and all:
        raise LaunchError("give either a composition (name or compose file) or --all, not both")
    if name_or_compose_path is None:
        return [_stop_composition(state) for state in running_compositions()]
    name = _composition_name(str(name_or_compose_path))
    state = read_state(name)
    if state is None:
        running = ", ".join(s["name"] for s in running_compositions()) or "none"
        raise LaunchError(
            f"composition {name!r} is not running (no {state_file(name)}); running: {running}", exit_code=1
        )
    return [_stop_composition(state)]


def _state_name(value: int) -> str:
    from umi_core import msgs

    return msgs.ServiceStatus.State.Name(value).removeprefix("STATE_")


def status(bus, timeout_s: float = 1.0) -> list[dict[str, Any]]:
    """Live services (liveliness tokens ``umi/<robot>/svc/<name>``) with their latest ServiceStatus.

    Only the bus's robot, unless its robot is "*". A live service whose status did not answer within
    ``timeout_s`` is listed with state "UNKNOWN".
    """
    from umi_core import msgs
    from umi_core.streams import SERVICE_TOKEN, stream

    robot = bus.robot or "*"
    # Both queries in flight at once; each returns when every matching answer is in (or at the timeout).
    tokens = bus.session.liveliness().get(SERVICE_TOKEN.format(robot=robot, name="*"), timeout=timeout_s)
    answers = bus.session.get(stream("svc/status").wildcard_key(robot=robot), timeout=timeout_s)
    statuses: dict[tuple[str, str], msgs.ServiceStatus] = {}
    for reply in answers:
        if reply.ok is None:
            continue
        parts = str(reply.ok.key_expr).split("/")  # umi/<robot>/svc/<name>/status
        msg = msgs.ServiceStatus()
        try:
            msg.ParseFromString(reply.ok.payload.to_bytes())
        except DecodeError:  # not ours to judge here: listed as UNKNOWN below
            continue
        statuses[(parts[1], parts[3])] = msg
    rows = []
    for reply in tokens:
        if reply.ok is None:
            continue
        parts = str(reply.ok.key_expr).split("/")  # umi/<robot>/svc/<name>
        key = (parts[1], parts[3])
        st = statuses.get(key)
        row: dict[str, Any] = {"service": key[1], "robot": key[0], "state": "UNKNOWN"}
        if st is not None:
            row.update(
                host=st.host,
                pid=st.pid,
                state=_state_name(st.state),
                uptime_s=st.uptime_s,
                target_rate_hz=st.target_rate_hz,
                loop_rate_hz=st.loop_rate_hz,
                jitter_p50_ms=st.period_jitter_p50_ms,
                jitter_p99_ms=st.period_jitter_p99_ms,
                overruns=st.overruns,
                dropped=st.dropped,
                rejected=st.rejected,
                last_event=st.last_event,
                metrics=dict(st.metrics),
                inputs=[
                    {
                        "key": i.key,
                        "rate_hz": i.rate_hz,
                        "latency_p50_ms": i.latency_p50_ms,
                        "latency_p99_ms": i.latency_p99_ms,
                        "received": i.received,
                        "lost": i.lost,
                        "dropped": i.dropped,
                    }
                    for i in st.inputs
                ],
            )
        rows.append(row)
    return sorted(rows, key=lambda r: (r["robot"], r["service"]))


# --- the daemon entry point of `umi up -d` ------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m umi_core.launcher",
        description="the supervisor process of `umi up -d` (use `umi up` instead)",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    p_up = sub.add_parser("up")
    p_up.add_argument("compose")
    p_up.add_argument("--host")
    p_up.add_argument("--set", dest="overrides", action="append", default=[])
    p_up.add_argument("--netem", dest="netem_specs", action="append", default=[])
    args = parser.parse_args(argv)
    try:
        return up(args.compose, args.host, args.overrides, args.netem_specs)
    except LaunchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code


if __name__ == "__main__":
    sys.exit(main())
