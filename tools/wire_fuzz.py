"""Fuzz the compiled bus functions (src/umi_core/_wire.c) under AddressSanitizer and UBSan against the Python
reference, for whoever edits the C file (it reads bytes straight off the network).

    .venv/bin/python tools/wire_fuzz.py [--cases 200000]

Compiles _wire.c with -fsanitize=address,undefined into a temporary folder, then reruns itself with libasan
preloaded: random payloads and a joint state cut short or with header bytes overwritten, each through the four
functions in C and in Python. A sanitizer report or a disagreement ends it with a non-zero status.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import random
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

SOURCE = Path(__file__).resolve().parents[1] / "src" / "umi_core" / "_wire.c"


def fuzz(so_path: str, cases: int) -> None:
    spec = importlib.util.spec_from_file_location("umi_core._wire", so_path)
    wire = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(wire)
    from umi_core.bench import joint_state_sample
    from umi_core.checks import PYTHON_WIRE as PY

    m = joint_state_sample()
    m.header.source, m.header.host, m.header.seq = "gw", "robot", 9
    good = m.SerializeToString()
    rng = random.Random(0)
    read = 0
    for i in range(cases):
        if i % 2:
            p = rng.randbytes(rng.randrange(0, 64))
        else:
            b = bytearray(good[: rng.randrange(1, len(good) + 1)])
            for _ in range(rng.randrange(1, 4)):
                b[rng.randrange(min(len(b), 40))] = rng.randrange(256)
            p = bytes(b)
        start, doubles_only = rng.randrange(0, len(p) + 2), bool(i & 2)
        assert wire.payload_may_be_non_finite(p, start, doubles_only) == PY["payload_may_be_non_finite"](
            p, start, doubles_only), p
        assert wire.body_may_be_non_finite(p, doubles_only) == PY["body_may_be_non_finite"](p, doubles_only), p
        assert wire.after_header(p) == PY["after_header"](p), p
        got = wire.read_header(p)
        if got is not None:  # the C reader may know less than protobuf's decoder, never something else
            read += 1
            assert got == PY["read_header"](p), (p, got)
    print(f"{cases} payloads, {read} headers read: C and Python agree, no sanitizer report")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=200_000)
    ap.add_argument("--so", help=argparse.SUPPRESS)  # the rerun under libasan
    args = ap.parse_args()
    if args.so:
        fuzz(args.so, args.cases)
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        so = Path(tmp) / f"_wire{sysconfig.get_config_var('EXT_SUFFIX')}"
        subprocess.run(["gcc", "-g", "-O1", "-fsanitize=address,undefined", "-fno-sanitize-recover=undefined",
                        "-fno-omit-frame-pointer", "-shared", "-fPIC", f"-I{sysconfig.get_paths()['include']}",
                        str(SOURCE), "-o", str(so)], check=True)
        asan = subprocess.run(["gcc", "-print-file-name=libasan.so"], capture_output=True, text=True,
                              check=True).stdout.strip()
        env = {**os.environ, "LD_PRELOAD": asan, "ASAN_OPTIONS": "detect_leaks=0"}  # CPython's own are noise
        return subprocess.run([sys.executable, __file__, "--cases", str(args.cases), "--so", str(so)],
                              env=env).returncode


if __name__ == "__main__":
    sys.exit(main())
