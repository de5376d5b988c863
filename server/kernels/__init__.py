"""Compiled kernels of the 1 kHz tick: one module per area, each the fused twin of numpy code that stays,
beside it, as the pure-Python reference.

Each part of the tick is a handful of small numpy calls (0.3–3 µs each, most of it call overhead on
7- and 6-vectors); a kernel does the same arithmetic in one call on preallocated arrays (its outputs are
parameters, nothing is allocated). Which path runs is chosen per process: ``ServerConfig.kernels`` /
``vilc-server --kernels compiled|reference`` (default compiled) calls :func:`configure`, and each object
of the tick reads :func:`compiled` when it is built. The two paths agree to rounding (tests/unit/
test_kernels.py: 1e-12 on well-conditioned inputs), not bit for bit: a BLAS product sums in its own order.

Why numba (``njit(cache=True)``): it compiles the numpy-style loops we already write, in the same file
and language, to machine code at the first call, caches it on disk between runs, and needs no compiler
on the user's machine (wheels for every platform we run on). The alternatives: Cython and a C extension
need a C toolchain at install time and a build step in the package, for a dozen small loops; mypyc
compiles typed Python but not numpy array arithmetic (each element access stays a Python call); pythran
needs a C++ toolchain at install time and is less widely kept. numba's costs are its import (about
0.3 s) and the first compile (seconds per kernel, once per machine and version, then read from the
cache); :func:`warm_up` pays both before the loop starts, and then stops the kernels from compiling
anything new, so that a cold compile can never land in a tick (a call with unforeseen argument types
raises instead, which the engine turns into a hold).

The cache: ``NUMBA_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/vilc/numba`` (``~/.cache/vilc/numba``),
so that it survives between runs and works when the installed package's folder is not writable.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

from vilc.server.config import KERNELS as MODES


def default_cache_dir() -> Path:
    """Where numba's cache goes when ``NUMBA_CACHE_DIR`` is not set: the user's cache folder."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "vilc" / "numba"


# numba reads NUMBA_CACHE_DIR when it is first imported: set it before any kernel module imports numba
os.environ.setdefault("NUMBA_CACHE_DIR", str(default_cache_dir()))

_mode = "compiled"
_warm_lock = threading.Lock()
_warm = False


def configure(mode: str) -> None:
    """Choose the path for objects built from now on: ``compiled`` (numba kernels) or ``reference`` (numpy)."""
    global _mode
    if mode not in MODES:
        raise ValueError(f"kernels: {mode!r} is not one of {', '.join(MODES)}")
    _mode = mode


def mode() -> str:
    """``"compiled"`` or ``"reference"``: which path the tick runs."""
    return _mode


def compiled() -> bool:
    """Whether objects built now use the compiled kernels."""
    return _mode == "compiled"


def warm_up(freeze: bool = False) -> None:
    """Compile every kernel (or load it from the cache) for the argument types the tick passes, so that no
    call in a tick compiles. ``freeze``: afterwards, let no kernel compile for new argument types (the
    server does this; tests that call kernels with other types do not)."""
    global _warm
    from vilc.server.kernels import registry

    with _warm_lock:
        if not _warm:
            registry.warm_up()
            _warm = True
        if freeze:
            registry.freeze()
