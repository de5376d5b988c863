"""Where a server comes from, for its ServerInfo and every recording: the package version and the git
revision of the code it runs."""

from __future__ import annotations

import subprocess
from importlib import metadata
from pathlib import Path


def package_version() -> str:
    """The installed vilc version, or ``0+unknown``."""
    try:
        return metadata.version("vilc")
    except metadata.PackageNotFoundError:
        return "0+unknown"


def git_revision() -> str:
    """The commit of the source tree the server runs from, or "" outside a checkout."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=2)
        if out.returncode == 0:
            dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain"], capture_output=True, text=True,
                                   timeout=2).stdout.strip()
            return out.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return ""
