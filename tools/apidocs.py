"""Build the API reference from the docstrings with pdoc, its warnings as errors (docs/api.md).

    python -m vilc.tools.apidocs api/       # write the HTML into api/
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("client", "protocol", "server")
#: runs when imported (the gripper worker's command line), and is no API
LEFT_OUT = ("vilc.server.backends.libfranka.__main__",)


def _walk(folder: Path, name: str, out: list[str], covered: bool = False) -> None:
    """Name what pdoc would not reach by itself: it walks a package's submodules unless the
    package's ``__all__`` hides them, and never walks into a namespace package (a folder without
    ``__init__.py``); a module named twice is an error to it. ``covered``: pdoc reaches ``name``."""
    regular = (folder / "__init__.py").exists()
    if regular and not covered:
        out.append(name)
    walks = regular and "__all__" not in (folder / "__init__.py").read_text()
    for path in sorted(folder.iterdir()):
        child = f"{name}.{path.stem}"
        if path.is_dir() and any(path.rglob("*.py")) and path.name != "__pycache__":
            _walk(path, child, out, covered=walks and (path / "__init__.py").exists())
        elif (path.suffix == ".py" and path.stem != "__init__" and not path.stem.endswith("_pb2") and not walks
              and child not in LEFT_OUT):
            out.append(child)


def modules() -> list[str]:
    """The module names to give pdoc: vilc.client, vilc.protocol, vilc.server and what their
    ``__all__`` would hide."""
    out: list[str] = []
    for pkg in PACKAGES:
        _walk(ROOT / pkg, f"vilc.{pkg}", out)
    return out + [f"!{name}" for name in LEFT_OUT]


def build(out_dir: Path) -> subprocess.CompletedProcess:
    """Run pdoc into ``out_dir`` with its warnings (a module that does not import, a docstring it
    cannot read) raised as errors; the completed process (return code 0: built)."""
    return subprocess.run([sys.executable, "-W", "error::UserWarning", "-m", "pdoc", "-o", str(out_dir), *modules()],
                          capture_output=True, text=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="the folder to write the HTML into")
    args = parser.parse_args(argv)
    done = build(args.out)
    sys.stdout.write(done.stdout)
    sys.stderr.write(done.stderr)
    if done.returncode == 0:
        print(f"API reference: {args.out / 'index.html'}")
    return done.returncode


if __name__ == "__main__":
    sys.exit(main())
