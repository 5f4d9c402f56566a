"""Regenerate the committed Python code of proto/ (``make proto``; tests check it has not drifted).

protoc comes from the pinned grpcio-tools of the ``dev`` extra, so everybody generates byte-identical code.
"""

from __future__ import annotations

import sys
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
PROTO_ROOT = REPO_ROOT / "proto"
GENERATED_ROOT = REPO_ROOT / "src"


def proto_files() -> list[Path]:
    return sorted(PROTO_ROOT.rglob("*.proto"))


def generate(out_dir: Path = GENERATED_ROOT) -> list[Path]:
    """Run protoc on every .proto under proto/ into ``out_dir``; returns the files written."""
    from grpc_tools import protoc  # dev-only dependency

    out_dir.mkdir(parents=True, exist_ok=True)
    files = [str(p.relative_to(PROTO_ROOT)) for p in proto_files()]
    args = ["protoc", f"-I{PROTO_ROOT}", f"--python_out={out_dir}", f"--pyi_out={out_dir}", *files]
    if protoc.main(args) != 0:
        raise RuntimeError(f"protoc failed on {files}")
    written = []
    for rel in files:
        stem = Path(rel).with_suffix("")
        for suffix in ("_pb2.py", "_pb2.pyi"):
            written.append(out_dir / f"{stem}{suffix}")
    # protoc writes no __init__.py; the packages must exist for imports like `from umi_msgs.v1 import ...`.
    for package_dir in {w.parent for w in written} | {w.parent.parent for w in written}:
        init = package_dir / "__init__.py"
        if package_dir != out_dir and not init.exists():
            init.write_text('"""Generated from proto/ by umi_core.protogen; do not edit."""\n')
    return written


if __name__ == "__main__":
    for path in generate():
        print(path.relative_to(REPO_ROOT))
    sys.exit(0)
