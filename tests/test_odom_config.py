"""A bad odom configuration is one sentence naming the field and exit code 78 (the launcher does not restart it)."""

from __future__ import annotations

import json
import socket
import subprocess

import pytest
from helpers import run_service_to_exit


def _run(tmp_path, params: dict) -> subprocess.CompletedProcess:
    return run_service_to_exit(tmp_path, "odom", "umi_odom.service:OdomService", "c1", json.dumps(params))


@pytest.mark.parametrize(("params", "expected"), [
    ({}, "services.odom.params.source is missing"),
    ({"source": "gps"}, "services.odom.params.source"),
    ({"source": "sim", "rate_hz": 100}, "rate_hz is not used"),
    ({"source": "iphone", "iphone": {"prot": 5555}}, "services.odom.params.iphone.prot is not a known field"),
    ({"source": "natnet", "natnet": {"natnet_version": "2.9"}}, "older than 3.0"),
    ({"source": "sim", "sim": {"latency_s": -1}}, "services.odom.params.sim.latency_s"),
])
def test_bad_params_are_one_sentence_naming_the_field(tmp_path, params, expected):
    result = _run(tmp_path, params)
    assert result.returncode == 78, result.stderr
    assert expected in result.stderr and result.stderr.count("\n") == 1, result.stderr


def test_iphone_port_in_use_is_a_config_error(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = _run(tmp_path, {"source": "iphone", "iphone": {"host": "127.0.0.1", "port": port}})
    assert result.returncode == 78, result.stderr
    assert f"cannot listen on 127.0.0.1:{port}" in result.stderr
