"""``vilc-server --viewer``: MuJoCo's own window (its passive viewer) on the simulated cell.

The window's thread draws on its own; the loop thread copies the simulation into it (``Handle.sync``)
between ticks, after the state is published, at most ``rate_hz`` times a second — never inside a tick.
A sync costs the copy of the scene (a few hundred µs here), taken from the slack before the next slot.
Without a display (no ``DISPLAY`` or ``WAYLAND_DISPLAY``, or GLFW cannot open a window) the server says
so and runs without it.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from typing import Any

log = logging.getLogger("vilc.server.viewer")

#: the window's refresh [Hz]; a screen shows no more
MAX_RATE_HZ = 60.0
OPEN_TIMEOUT_S = 15.0


def display() -> str:
    """The display a window would open on ('' when there is none)."""
    return os.environ.get("WAYLAND_DISPLAY") or os.environ.get("DISPLAY") or ""


class PassiveViewer:
    """A handle on MuJoCo's passive viewer; :meth:`maybe_sync` is the loop thread's between-tick work."""

    def __init__(self, handle: Any, rate_hz: float = MAX_RATE_HZ) -> None:
        self.handle = handle
        self.period_ns = int(1e9 / min(rate_hz, MAX_RATE_HZ))
        self._next = 0
        self.syncs = 0
        self.closed = False

    @classmethod
    def open(cls, backend: Any, rate_hz: float = MAX_RATE_HZ) -> "PassiveViewer | None":
        """The window on ``backend``'s simulation, or None (logged: why) where none can open."""
        if not getattr(backend, "simulated", False) or not hasattr(backend, "m"):
            log.warning("--viewer: the %s backend has no simulation to show; running without a window",
                        type(backend).__name__)
            return None
        where = display()
        if not where:
            log.warning("--viewer: no display here (neither DISPLAY nor WAYLAND_DISPLAY is set); running without "
                        "MuJoCo's window (vilc view draws the arm in a browser instead)")
            return None
        try:
            import mujoco.viewer
        except Exception as exc:  # GLFW missing or unusable
            log.warning("--viewer: MuJoCo's viewer cannot load (%s: %s); running without a window",
                        type(exc).__name__, exc)
            return None
        # launch_passive waits for its window thread, which never answers when GLFW fails on this display:
        # wait for it on a thread of our own, with a limit
        box: list[Any] = []

        def launch() -> None:
            try:
                box.append(mujoco.viewer.launch_passive(backend.m, backend.d, show_left_ui=False, show_right_ui=False))
            except Exception as exc:
                box.append(exc)

        t = threading.Thread(target=launch, name="vilc-viewer-open", daemon=True)
        t.start()
        t.join(OPEN_TIMEOUT_S)
        if not box or isinstance(box[0], Exception):
            why = f"{type(box[0]).__name__}: {box[0]}" if box else f"no window within {OPEN_TIMEOUT_S:g} s"
            log.warning("--viewer: MuJoCo's window did not open on display %s (%s); running without it", where, why)
            return None
        log.info("--viewer: MuJoCo's window is open on display %s (synced at %.0f Hz between ticks)", where,
                 1e9 / max(1, int(1e9 / min(rate_hz, MAX_RATE_HZ))))
        return cls(box[0], rate_hz)

    def maybe_sync(self) -> None:
        """On the loop thread, between ticks: copy the simulation into the window when a frame is due."""
        if self.closed:
            return
        now = time.perf_counter_ns()
        if now < self._next:
            return
        self._next = now + self.period_ns
        if not self.handle.is_running():  # the user closed the window: the server runs on without it
            self.closed = True
            log.info("--viewer: MuJoCo's window was closed; the server runs on")
            return
        self.handle.sync()
        self.syncs += 1

    def close(self) -> None:
        """Close the viewer's window (once)."""
        if not self.closed:
            self.closed = True
            try:
                self.handle.close()
            except Exception:  # the window's thread may be gone already
                pass
