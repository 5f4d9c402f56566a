"""Compose files: the shipped ones load; malformed ones give one clear sentence naming the field."""

from __future__ import annotations

import pytest
from helpers import REPO_ROOT

from umi_core.compose import ComposeError, load, parse_overrides
from umi_core.netem import NetemRule, parse_rules

GOOD = """
name: t
robot: go2
network:
  router: {host: local, listen: [tcp/127.0.0.1:7447]}
  hosts:
    local: {connect: [tcp/127.0.0.1:7447]}
netem:
  - {key: umi/*/joints/command, delay_ms: 20}
services:
  pinger:
    host: local
    run: runtime_fixtures:Pinger
    params: {rate_hz: 10.0}
"""


@pytest.mark.parametrize("name", ["sim", "robot", "desktop"])
def test_shipped_compose_files_load(name):
    compose = load(REPO_ROOT / "compose" / f"{name}.yaml")
    assert compose.name == name and compose.services


def _write(tmp_path, text):
    path = tmp_path / "c.yaml"
    path.write_text(text)
    return path


def test_good_file_and_overrides(tmp_path):
    compose = load(_write(tmp_path, GOOD), ["pinger.rate_hz=25", "pinger.gripper_width_m=0.02"])
    assert compose.services["pinger"].params == {"rate_hz": 25, "gripper_width_m": 0.02}
    assert compose.netem[0].delay_ms == 20
    assert compose.services["pinger"].restart.policy == "on-failure"


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (("robot: go2\n", ""), "robot is missing"),
        (("robot: go2", "robot: Go 2"), "robot: 'Go 2' must be lower-case"),
        (("host: local\n    run", "host: robot\n    run"), "services.pinger.host 'robot' is not one of network.hosts"),
        (("params: {rate_hz: 10.0}", "params: {rate_hz: 10.0}\n    restart: sometimes"),
         "services.pinger.restart.policy: Input should be 'no', 'on-failure' or 'always'"),
        (("params: {rate_hz: 10.0}", "params: {rate_hz: fast}"), "services.pinger.params.rate_hz"),
        (("params: {rate_hz: 10.0}", "params: {rate: 10.0}"), "services.pinger.params.rate is not a known field"),
        (("delay_ms: 20", "delay_ms: -1"), "netem.0.delay_ms"),
        (("umi/*/joints/command", "umi//x"), "not a valid Zenoh key expression"),
        (("run: runtime_fixtures:Pinger", "run: runtime_fixtures.Pinger"), "services.pinger.run"),
        (("run: runtime_fixtures:Pinger", "run: no_such_module:X"), "cannot import no_such_module"),
        (("  hosts:", "  hostz:"), "network.hostz is not a known field"),
        (("name: t", "name: t\n  - broken: [yaml"), "is not valid YAML"),
    ],
)
def test_malformed_file_is_one_clear_sentence(tmp_path, monkeypatch, edit, message):
    monkeypatch.syspath_prepend(str(REPO_ROOT / "tests"))
    old, new = edit
    assert old in GOOD
    path = _write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(ComposeError) as err:
        load(path)
    text = str(err.value)
    assert message in text, text
    assert str(path) in text and "\n" not in text


def test_missing_file_and_bad_override(tmp_path):
    with pytest.raises(ComposeError, match="does not exist"):
        load(tmp_path / "nope.yaml")
    with pytest.raises(ComposeError, match="SERVICE.PARAM=VALUE"):
        parse_overrides(["rate_hz=3"])
    with pytest.raises(ComposeError, match="has no such service"):
        load(_write(tmp_path, GOOD), ["wbc.rate_hz=3"], check_params=False)


def test_netem_spec_parsing():
    rules = parse_rules("umi/*/joints/command delay=20ms jitter=2ms drop=1%; umi/*/odom/pose delay=0.1s")
    assert rules == [
        NetemRule(key="umi/*/joints/command", delay_ms=20, jitter_ms=2, drop=0.01),
        NetemRule(key="umi/*/odom/pose", delay_ms=100),
    ]
    with pytest.raises(ValueError, match="delay=20ms"):
        parse_rules("umi/** delay=fast")
    with pytest.raises(ValueError, match="not understood"):
        parse_rules("umi/** latency=3ms")
