"""The list of kernels (numba dispatchers) and their warm-up calls: :func:`kernel` registers one."""

from __future__ import annotations

from collections.abc import Callable

import numba

#: every kernel the tick calls, for warm_up and freeze
KERNELS: list = []
#: per kernel module, a function that calls each of its kernels once with the tick's argument types
_WARMERS: list[Callable[[], None]] = []


def kernel(fn):
    """A tick kernel: compiled with numba, cached on disk, numpy's floating-point error semantics (a
    division by zero gives inf or NaN, as numpy does, instead of raising)."""
    d = numba.njit(cache=True, error_model="numpy")(fn)
    KERNELS.append(d)
    return d


def inline(fn):
    """A helper called only from kernels (compiled into them)."""
    return numba.njit(cache=True, error_model="numpy")(fn)


def warmer(fn: Callable[[], None]) -> Callable[[], None]:
    """Register ``fn`` to be called by :func:`warm_up` (a decorator)."""
    _WARMERS.append(fn)
    return fn


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel by calling each registered warmer once."""
    from vilc.server.kernels import (dynamics, impedance, joint, law, measurement, mlp, observer,  # noqa: F401
                                      telemetry, torque, trajectory)

    for fn in _WARMERS:
        fn()


def freeze() -> None:
    """Forbid further compiles: a kernel called with new types raises instead of compiling in a tick."""
    for d in KERNELS:
        d.disable_compile()
