"""The two Python bindings of libfranka, imported on demand, and what both arms share of them."""

from __future__ import annotations

import logging
from types import ModuleType

from vilc.server.errors import ConfigError

log = logging.getLogger("vilc.server.libfranka")

REALTIME = ("ignore", "enforce")
#: libfranka's cut-off frequency that turns its torque low-pass filter off (vilc's safety layer shapes torques)
NO_LOWPASS_HZ = 1000.0


def import_pylibfranka() -> ModuleType:
    """Franka's Python bindings (``pylibfranka``, the FR3); ConfigError saying how to install them."""
    try:
        import pylibfranka
    except ImportError as exc:
        raise ConfigError(f"the libfranka backend for the FR3 needs Franka's Python bindings ({exc}): "
                          "pip install pylibfranka   (0.21 or newer; torque control runs on any Linux with "
                          "libfranka.realtime = \"ignore\", a PREEMPT_RT kernel is needed for \"enforce\")") from None
    return pylibfranka


def import_panda_py() -> ModuleType:
    """libfranka 0.9 as panda-python bundles it (the Panda); ConfigError saying how to install it."""
    try:
        from panda_py import libfranka as module
    except ImportError as exc:
        raise ConfigError(f"the libfranka backend for the Panda needs libfranka 0.9, which panda-python bundles ({exc}): "
                          "pip install panda-python   (its PyPI build is libfranka 0.9.2, for a Panda on system 4.2; "
                          "for an FR3 use --robot-model fr3)") from None
    libfranka: ModuleType = module  # (its stubs are missing: typed here)
    return libfranka


#: words of libfranka's messages for errors of the robot (the connection is fine), not of the network
ROBOT_SIDE_WORDS = ("aborted", "rejected", "reflex", "Reflex", "violation")


def _message(exc: BaseException) -> str:
    return str(exc).strip() or type(exc).__name__


def _classes(module: ModuleType, *names: str) -> tuple[type, ...]:
    """The exception classes ``names`` that ``module`` has (panda-python exports none)."""
    return tuple(c for c in (getattr(module, n, None) for n in names) if isinstance(c, type))
