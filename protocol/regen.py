"""Regenerate the ``*_pb2.py`` modules of this folder from its ``*.proto`` files.

    python -m vilc.protocol.regen            # rewrite the generated modules
    python -m vilc.protocol.regen --check    # exit 1 when a generated module is stale

Needs the ``dev`` or ``test`` extra (``grpcio-tools``, which bundles ``protoc``). The protos are
compiled as ``vilc/protocol/<name>.proto`` so that generated imports read
``from vilc.protocol import common_pb2`` and the descriptors carry the package path.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent


def proto_files() -> list[Path]:
    """The ``*.proto`` files of this folder, sorted."""
    return sorted(HERE.glob("*.proto"))


def generate(out_dir: Path) -> list[Path]:
    """Compile every proto into ``out_dir/vilc/protocol``; returns the generated files."""
    try:
        from grpc_tools import protoc
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise SystemExit("regenerating needs grpcio-tools: pip install -e '.[dev]'") from exc
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "vilc" / "protocol"
        src.mkdir(parents=True)
        for p in proto_files():
            shutil.copy(p, src / p.name)
        out = out_dir / "vilc" / "protocol"
        out.mkdir(parents=True, exist_ok=True)
        wkt = Path(protoc.__file__).parent / "_proto"  # google/protobuf/*.proto (skill.proto's Any)
        args = ["protoc", f"-I{tmp}", f"-I{wkt}", f"--python_out={out_dir}", f"--pyi_out={out_dir}"]
        args += [f"vilc/protocol/{p.name}" for p in proto_files()]
        if protoc.main(args) != 0:
            raise SystemExit("protoc failed: " + " ".join(args))
    return sorted(out.glob("*_pb2.py*"))


def main(argv: list[str] | None = None) -> int:
    """Regenerate the modules (``--check``: only report stale ones); the exit status, 1 when stale."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only report stale generated modules")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        fresh = generate(Path(tmp))
        stale = [f.name for f in fresh if not (HERE / f.name).exists() or (HERE / f.name).read_bytes() != f.read_bytes()]
        if args.check:
            for name in stale:
                print(f"stale: protocol/{name} (run: python -m vilc.protocol.regen)")
            return 1 if stale else 0
        for f in fresh:
            shutil.copy(f, HERE / f.name)
        print(f"regenerated {len(fresh)} files in {HERE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
