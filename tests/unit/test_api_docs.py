"""The API reference (docs/api.md): pdoc builds it from the docstrings, with its warnings as errors
(a module that does not import, a docstring pdoc cannot read)."""

from __future__ import annotations

import pytest

from vilc.tools import apidocs


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_the_api_reference_builds_without_warnings(tmp_path):
    done = apidocs.build(tmp_path)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-4000:]
    pages = {p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*.html")}
    for page in ("vilc/client/requests.html", "vilc/server/skills/registry.html", "vilc/protocol/codec.html",
                 "vilc/server/backends/base.html", "vilc/server/backends/libfranka/fr3.html"):
        assert page in pages
    assert "Capabilities" in (tmp_path / "vilc/server/skills/base.html").read_text()
    assert "vilc/server/backends/libfranka/__main__.html" not in pages
