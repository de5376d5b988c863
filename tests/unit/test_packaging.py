"""pyproject.toml lists every package of the four folders: a `pip install .` (not editable) ships them all."""

import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10: the same parser from PyPI
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[2]


def test_every_python_folder_is_a_listed_package():
    conf = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(conf["packages"])
    found = set()
    mapped = [ROOT / folder for folder in conf["package-dir"].values()]
    for name, folder in conf["package-dir"].items():
        for py in (ROOT / folder).rglob("*.py"):
            rel = py.parent.relative_to(ROOT / folder)
            # a folder inside another that package-dir maps itself (tools/gym → vilc.gym) is that package's
            inner = any(m != ROOT / folder and m.is_relative_to(ROOT / folder) and py.parent.is_relative_to(m)
                        for m in mapped)
            if "__pycache__" not in rel.parts and not inner:
                found.add(".".join([name, *rel.parts]))
    assert found - listed == set(), f"add these to [tool.setuptools] packages: {sorted(found - listed)}"
    assert listed - found == set(), f"listed but without Python files: {sorted(listed - found)}"
