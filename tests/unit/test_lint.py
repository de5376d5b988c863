"""Lint and types, as part of the test command: ruff (pyproject's rules) on the whole tree, mypy on
vilc.protocol, vilc.server and vilc.client (pyproject's settings: per-module strict flags for the
modules listed, the modules not clean yet listed too)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("protocol", "server", "client", "tools")  # folders mapped onto vilc.<name> (pyproject.toml)


def _tool(module: str) -> None:
    if subprocess.run([sys.executable, "-c", f"import {module}"], capture_output=True).returncode:
        pytest.fail(f"{module} is not installed: pip install -e '.[test]'")


def test_ruff_finds_nothing():
    _tool("ruff")
    out = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "--output-format", "concise", str(ROOT)],
                         capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_mypy_finds_nothing(tmp_path):
    _tool("mypy")
    # mypy resolves vilc.* from a tree of links (the editable install maps vilc onto the top-level folders)
    (tmp_path / "vilc").mkdir()
    for name in PACKAGES:
        (tmp_path / "vilc" / name).symlink_to(ROOT / name)
    cache = Path(os.environ.get("VILC_MYPY_CACHE", ROOT / ".mypy_cache"))
    out = subprocess.run(
        [sys.executable, "-m", "mypy", "--config-file", str(ROOT / "pyproject.toml"), "--cache-dir", str(cache),
         "-p", "vilc.protocol", "-p", "vilc.server", "-p", "vilc.client"],
        capture_output=True, text=True, cwd=tmp_path, env={**os.environ, "MYPYPATH": str(tmp_path)}, timeout=580)
    assert out.returncode == 0, out.stdout[-6000:] + out.stderr[-2000:]
