"""Compose files: the one picture of a deployment (which service, on which host, with which parameters).

A compose file names the robot, the Zenoh network of each host (and where an embedded router runs), latency
injection rules and the services. Loading validates everything, including each service's own parameters against
its config model, and turns the first problem into one sentence that names the file and the field.
"""

from __future__ import annotations

import importlib
import re
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from umi_core import streams
from umi_core.netem import NetemRule

# The sim-in-the-loop composition of this checkout (what `make demo` runs), found from the package's own place
# so that the commands defaulting to it (`umi demo`, `umi bench wbc`, `umi latency-sweep`) work from any folder.
SIM_COMPOSE = Path(__file__).resolve().parents[2] / "compose" / "sim.yaml"
SIM_COMPOSE_SHOWN = "compose/sim.yaml"  # how --help shows it

_NAME = re.compile(r"^[a-z][a-z0-9_\-]*$")


class ComposeError(ValueError):
    """A compose file or override that cannot be used; the message is meant for the user as it is."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class RouterSpec(_Strict):
    host: str = Field(description="host whose launcher runs the embedded router")
    listen: list[str] = Field(min_length=1, description="endpoints the router listens on, e.g. tcp/0.0.0.0:7447")


class HostNetwork(_Strict):
    mode: Literal["peer", "client"] = "peer"
    connect: list[str] = Field(default_factory=list, description="endpoints to connect to (routers or peers)")
    listen: list[str] = Field(default_factory=list, description="endpoints this host's sessions listen on")
    # Extra Zenoh settings as json5 paths, e.g. {"transport/link/tx/lease": 3000}.
    zenoh: dict[str, Any] = Field(default_factory=dict)


class NetworkSpec(_Strict):
    multicast_scouting: bool = Field(False, description="off by default: endpoints are explicit")
    router: RouterSpec | None = None
    hosts: dict[str, HostNetwork] = Field(min_length=1)


class RestartSpec(_Strict):
    policy: Literal["no", "on-failure", "always"] = "on-failure"
    max_restarts: int = Field(10, ge=0, description="give up after this many restarts in a row")
    backoff_s: float = Field(0.5, gt=0, description="first delay before a restart; doubles each time")
    backoff_max_s: float = Field(10.0, gt=0)
    stable_after_s: float = Field(10.0, gt=0, description="a run this long resets the backoff")


class SchedSpec(_Strict):
    """How the OS schedules the service's process (as `chrt -f` / `taskset` would): a control loop sharing a
    small computer with a simulator, a recorder and a camera gets the CPU when its input arrives."""

    realtime_priority: int | None = Field(
        None, ge=1, le=98, description="SCHED_FIFO priority for every thread of the process (needs root or "
        "CAP_SYS_NICE; without them the service runs normally and says so)")
    cpus: list[int] | None = Field(None, min_length=1, description="CPU affinity, e.g. [1]")


class ServiceSpec(_Strict):
    host: str
    run: str = Field(description="module:Class of the service, e.g. umi_core.record:RecorderService")
    restart: RestartSpec = Field(default_factory=RestartSpec)
    params: dict[str, Any] = Field(default_factory=dict)
    env: dict[str, str] = Field(default_factory=dict)
    sched: SchedSpec = Field(default_factory=SchedSpec)

    @field_validator("restart", mode="before")
    @classmethod
    def _restart_shorthand(cls, value: Any) -> Any:
        return {"policy": value} if isinstance(value, str) else value

    @field_validator("run")
    @classmethod
    def _module_class(cls, value: str) -> str:
        if not re.fullmatch(r"[\w.]+:\w+", value):
            raise ValueError(f"{value!r} is not of the form package.module:ClassName")
        return value


class Compose(_Strict):
    name: str
    robot: str = Field(description="robot id used in every key: umi/<robot>/...")
    network: NetworkSpec
    netem: list[NetemRule] = Field(default_factory=list)
    services: dict[str, ServiceSpec] = Field(default_factory=dict)
    # Filled by load(): where the file came from (for messages and for the launcher's children).
    path: Path | None = Field(None, exclude=True)

    @field_validator("name", "robot")
    @classmethod
    def _plain_name(cls, value: str) -> str:
        if not _NAME.match(value):
            raise ValueError(f"{value!r} must be lower-case letters, digits, '_' or '-', starting with a letter")
        return value

    @model_validator(mode="after")
    def _hosts_exist(self) -> Compose:
        hosts = self.network.hosts
        if self.network.router and self.network.router.host not in hosts:
            raise ValueError(
                f"network.router.host {self.network.router.host!r} is not one of network.hosts ({', '.join(hosts)})"
            )
        for name, svc in self.services.items():
            if not _NAME.match(name):
                raise ValueError(f"services.{name}: service names must be lower-case letters, digits, '_' or '-'")
            if svc.host not in hosts:
                raise ValueError(f"services.{name}.host {svc.host!r} is not one of network.hosts ({', '.join(hosts)})")
        return self

    def services_on(self, host: str | None) -> dict[str, ServiceSpec]:
        return {n: s for n, s in self.services.items() if host is None or s.host == host}

    def where(self, field: str) -> str:
        return f"{self.path or 'compose file'}: {field}"


def _first_error(exc: ValidationError) -> str:
    # A misspelt field shows up twice: as unknown and as the missing one it was meant to be; the first is the cause.
    errors = sorted(exc.errors(), key=lambda e: e["type"] != "extra_forbidden")
    err = errors[0]
    loc = ".".join(str(p) for p in err["loc"])
    msg = err["msg"].removeprefix("Value error, ")
    if err["type"] == "missing":
        return f"{loc} is missing"
    if err["type"] == "extra_forbidden":
        return f"{loc} is not a known field"
    return f"{loc}: {msg}" if loc else msg


def parse_overrides(overrides: list[str]) -> dict[str, dict[str, Any]]:
    """``["wbc.rate_hz=50", "recorder.output=run.mcap"]`` -> ``{"wbc": {"rate_hz": 50}, ...}`` (YAML-typed values)."""
    out: dict[str, dict[str, Any]] = {}
    for item in overrides:
        target, sep, value = item.partition("=")
        service, dot, param = target.partition(".")
        if not sep or not dot or not service or not param:
            raise ComposeError(f"override {item!r} is not of the form SERVICE.PARAM=VALUE (e.g. wbc.rate_hz=50)")
        try:
            parsed = yaml.safe_load(value) if value else ""
        except yaml.YAMLError:
            parsed = value
        node = out.setdefault(service, {})
        *parents, leaf = param.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = parsed
    return out


def _merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    merged = dict(base)
    for k, v in extra.items():
        merged[k] = _merge(merged[k], v) if isinstance(v, dict) and isinstance(merged.get(k), dict) else v
    return merged


def load(path: str | Path, overrides: list[str] | None = None, *, check_params: bool = True) -> Compose:
    """Read and validate a compose file (+ SERVICE.PARAM=VALUE overrides). Raises ComposeError."""
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ComposeError(f"compose file {path} does not exist") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        raise ComposeError(f"{path}{where} is not valid YAML: {getattr(exc, 'problem', exc)}") from None
    if not isinstance(raw, dict):
        raise ComposeError(f"{path} must be a mapping with name, robot, network and services")
    try:
        compose = Compose.model_validate(raw)
    except ValidationError as exc:
        raise ComposeError(f"{path}: {_first_error(exc)}") from None
    compose.path = path
    for service, params in parse_overrides(overrides or []).items():
        if service not in compose.services:
            raise ComposeError(f"override for {service!r}: {path} has no such service ({', '.join(compose.services)})")
        spec = compose.services[service]
        spec.params = _merge(spec.params, params)
    if check_params:
        for name in compose.services:
            service_config(compose, name)
    return compose


def import_service_class(compose: Compose, name: str) -> type:
    spec = compose.services[name]
    module_name, _, class_name = spec.run.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ComposeError(f"{compose.where(f'services.{name}.run')}: cannot import {module_name} ({exc})") from None
    cls = getattr(module, class_name, None)
    if cls is None:
        raise ComposeError(f"{compose.where(f'services.{name}.run')}: {module_name} has no {class_name}")
    return cls


def service_config(compose: Compose, name: str) -> BaseModel:
    """Validate one service's params against its Config model; errors name the field."""
    cls = import_service_class(compose, name)
    try:
        return cls.Config.model_validate(compose.services[name].params)
    except ValidationError as exc:
        raise ComposeError(f"{compose.where(f'services.{name}.params')}.{_first_error(exc)}") from None
    except streams.UnknownStreamError as exc:
        raise ComposeError(f"{compose.where(f'services.{name}.params')}: {exc}") from None
