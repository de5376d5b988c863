"""Shared fixtures. Integration tests start ``vilc-server`` processes on free loopback ports and stop
them by their own PIDs (tools.embedded.EmbeddedServer)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels():
    """Fill numba's cache once, before any test starts a server: a cold compile of every kernel takes
    10-60 s of a fresh clone's first server start (the CPU of a whole machine on a slow one), which
    would otherwise land in whichever test came first, inside its start-up timeout."""
    subprocess.run([sys.executable, "-c", "from vilc.server import kernels; kernels.warm_up()"], check=True,
                   timeout=1200)

JOINT_ATOL = 1e-3  # rad: goto_joints final error (issue acceptance)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def panda():
    from vilc.server import description

    return description.panda()


def random_joints(desc, rng: np.random.Generator, margin: float = 0.2) -> np.ndarray:
    lo, hi = desc.q_min + margin, desc.q_max - margin
    return lo + (hi - lo) * rng.random(desc.dof)


@pytest.fixture
def lockstep_server():
    from vilc.tools.embedded import EmbeddedServer

    servers = []

    def start(**kw):
        kw.setdefault("clock", "lockstep")
        s = EmbeddedServer(**kw)
        servers.append(s)
        return s

    yield start
    for s in servers:
        s.stop()
