"""Shared by the odom tests: a compose file with one odom service, the service as its own process, a bus to it."""

from __future__ import annotations

import base64
import json
import math
import struct
import subprocess
import sys
from contextlib import contextmanager

import numpy as np
from helpers import start_service, wait_for

from umi_core import msgs
from umi_core.bus import Bus, zenoh_config
from umi_core.launcher import terminate_child
from umi_odom.geometry import rpy_to_matrix, transform


@contextmanager
def odom_process(tmp_path, robot: str, params: dict):
    """Start ``python -m umi_core.run <compose> odom``; once its first RUNNING status arrived (its source is up and
    our bus is linked to it) yield (process, bus, statuses received so far and later); stop it cleanly."""
    proc, port = start_service(tmp_path, "odom", "umi_odom.service:OdomService", robot, json.dumps(params),
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        with Bus(zenoh_config(mode="peer", connect=[f"tcp/127.0.0.1:{port}"]), robot=robot) as bus:
            statuses: list[msgs.ServiceStatus] = []
            bus.subscriber("svc/status", statuses.append, name="odom")
            wait_for(lambda: proc.poll() is not None or any(
                st.state == msgs.ServiceStatus.STATE_RUNNING for st in statuses), 30.0, what="odom running")
            assert proc.poll() is None, f"odom exited with {proc.returncode}"
            yield proc, bus, statuses
    finally:
        sys.stderr.write(terminate_child(proc))  # pytest shows a child's log only for a failed test


def wait_status(statuses: list[msgs.ServiceStatus], predicate, timeout_s: float, what: str) -> msgs.ServiceStatus:
    """The first status (newest first) for which predicate(metrics) holds."""
    def find():
        for s in reversed(statuses):
            if s.state == msgs.ServiceStatus.STATE_RUNNING and predicate(s.metrics):
                return s
        return None
    return wait_for(find, timeout_s, interval_s=0.1, what=what)


# --- the iPhoneVIO app's payload ----------------------------------------------------------------------------------
def arkit_payload(ar_phone: np.ndarray, stamp_s: float) -> str:
    """What the iPhoneVIO app sends: simd_float4x4 memory (columns one after the other) + the float64 timestamp."""
    columns = [float(v) for v in np.asarray(ar_phone).T.reshape(-1)]
    return base64.b64encode(struct.pack("<16fd", *columns, stamp_s)).decode()


def _with(ar_phone: np.ndarray, row: int, col: int, value: float) -> np.ndarray:
    t = ar_phone.copy()
    t[row, col] = value
    return t


GOOD_AR_PHONE = transform(rpy_to_matrix(0.1, 0.2, 0.3), np.array([0.5, 1.0, -0.5]))
# One payload per reject reason of the decoder.
MALFORMED = {
    "not_a_string": b"\x00" * 72,
    "bad_base64": "this is not base64!",
    "wrong_length": base64.b64encode(b"\x00" * 64).decode(),
    "non_finite": arkit_payload(_with(GOOD_AR_PHONE, 0, 3, math.nan), 10.0),
    "bad_last_row": arkit_payload(_with(GOOD_AR_PHONE, 3, 0, 0.5), 10.0),
    "not_orthonormal": arkit_payload(GOOD_AR_PHONE @ np.diag([1.2, 1.0, 1.0, 1.0]), 10.0),
    "not_right_handed": arkit_payload(GOOD_AR_PHONE @ np.diag([-1.0, 1.0, 1.0, 1.0]), 10.0),
    "bad_timestamp": arkit_payload(GOOD_AR_PHONE, -1.0),
}
