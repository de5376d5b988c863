"""The README's example script runs as written (against a server on another port) and leaves a recording."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

from vilc.client.recording import load
from vilc.tools.embedded import EmbeddedServer

ROOT = Path(__file__).resolve().parents[2]


def _example() -> str:
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Driving an arm"):]
    match = re.search(r"```python\n(.*?)```", section, re.S)
    assert match, "the README's 'Driving an arm' section has no python block"
    return match.group(1)


@pytest.mark.timeout(180)
def test_the_readme_example_runs(tmp_path):
    code = _example()
    assert 'connect="tcp/127.0.0.1:7447"' in code
    with EmbeddedServer(clock="lockstep", log_path=tmp_path / "server.log") as server:
        script = tmp_path / "example.py"
        script.write_text(code.replace("tcp/127.0.0.1:7447", server.endpoint))
        out = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=150)
        assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-3000:]
    rec = load(tmp_path / "run.mcap")
    seq = rec.state["seq"].astype("int64")
    assert seq.size > 4000  # the 5 s of guide mode, every tick
    assert (seq[1:] - seq[:-1] == 1).all()
