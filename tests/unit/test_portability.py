"""Python 3.10 (Ubuntu 22.04's): no 3.11-only syntax in the package, and the configuration's TOML parser
falls back to ``tomli`` where ``tomllib`` does not exist."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
FOLDERS = ("protocol", "server", "client", "tools", "tests")


@pytest.mark.parametrize("folder", FOLDERS)
def test_every_module_parses_as_python_3_10(folder):
    bad = []
    for path in sorted((ROOT / folder).rglob("*.py")):
        try:
            ast.parse(path.read_text(), filename=str(path), feature_version=(3, 10))
        except SyntaxError as exc:
            bad.append(f"{path.relative_to(ROOT)}:{exc.lineno}: {exc.msg}")
    assert not bad, "syntax newer than Python 3.10:\n" + "\n".join(bad)


def test_without_tomllib_the_configuration_is_read_with_tomli(tmp_path):
    pytest.importorskip("tomli")
    toml = tmp_path / "server.toml"
    toml.write_text('robot = "left"\n[stream_gate]\nmax_jump_m = 0.02\n')
    code = f"""
import sys
sys.version_info = (3, 10, 12, "final", 0)  # what Ubuntu 22.04 runs
sys.modules["tomllib"] = None  # and it has no tomllib: importing it raises ImportError
from vilc.server import config
cfg = config.load({str(toml)!r})
print(config.tomllib.__name__, cfg.robot, cfg.stream_gate.max_jump_m)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["tomli", "left", "0.02"]
