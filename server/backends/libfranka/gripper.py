"""The Franka Hand: a client in the server, its worker process (``python -m vilc.server.backends.libfranka
gripper-worker PACKAGE IP``), and the JSON-lines pipe between them."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import threading
import time
from typing import IO, Any

import numpy as np

from vilc.server.backends.base import Gripper, GripperReply
from vilc.server.backends.libfranka.libs import _message, import_panda_py, import_pylibfranka

log = logging.getLogger("vilc.server.libfranka")

#: how long a gripper command may take [s] (homing a Franka Hand takes a few seconds)
COMMAND_TIMEOUT_S = 30.0
#: how long the gripper worker may take to connect [s]
WORKER_START_S = 20.0


class LibfrankaGripper(Gripper):
    """The Franka Hand through libfranka's ``Gripper``, driven from a worker process.

    libfranka's Gripper calls hold the Python GIL for as long as they block (measured with
    pylibfranka 0.21.3: a ``move`` of 0.6 s stops every other thread of the process for 0.6 s, and
    the 1 kHz loop misses its cycles), so the hand lives in its own process
    (``python -m vilc.server.backends.libfranka gripper-worker PACKAGE IP``), which also streams its
    width. Commands block until the hand is done (seconds): call them from a worker thread, never
    from the loop. :meth:`width` and ``RobotState.gripper_width`` never block.
    """

    def __init__(self, package: str, ip: str, max_width: float, timeout_s: float = COMMAND_TIMEOUT_S) -> None:
        self.package = package
        self.ip = ip
        self.max_width = max_width
        self.timeout_s = timeout_s
        self._width = 0.0
        self._lock = threading.Lock()  # one command at a time (the hand does one thing at a time)
        self._reply: dict[str, Any] | None = None
        self._replied = threading.Condition()
        self._next_id = 1
        self._ready = threading.Event()
        self._fatal = ""
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "vilc.server.backends.libfranka", "gripper-worker", package, ip],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)
        assert self.proc.stdin is not None and self.proc.stdout is not None  # both are pipes (PIPE above)
        self._to_worker: IO[str] = self.proc.stdin
        self._from_worker: IO[str] = self.proc.stdout
        self._reader = threading.Thread(target=self._read, name="vilc-gripper", daemon=True)
        self._reader.start()
        if not self._ready.wait(WORKER_START_S) or self._fatal:
            why = self._fatal or f"no answer within {WORKER_START_S:g} s"
            self.close()
            raise ConnectionError(why)

    @property
    def alive(self) -> bool:
        """Whether the gripper's worker process still runs."""
        return self.proc.poll() is None

    def _read(self) -> None:
        for line in self._from_worker:
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            if np.isfinite(msg.get("width", np.nan)):
                self._width = float(msg["width"])
            if msg.get("max_width", 0) > 0:
                self.max_width = float(msg["max_width"])
            if "fatal" in msg:
                self._fatal = str(msg["fatal"])
                self._ready.set()
            elif "ready" in msg:
                self._ready.set()
            elif "reply" in msg:
                with self._replied:
                    self._reply = msg
                    self._replied.notify_all()
        with self._replied:  # the worker is gone: wake whoever waits
            self._replied.notify_all()

    def close(self) -> None:
        """Stop the worker (by its own PID): end of input first, then SIGTERM, then SIGKILL."""
        proc = self.proc
        if proc.poll() is None:
            try:
                self._to_worker.close()
                proc.wait(2.0)
            except (OSError, subprocess.TimeoutExpired):
                proc.terminate()
                try:
                    proc.wait(2.0)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(2.0)

    def _call(self, op: str, *args: float) -> GripperReply:
        with self._lock:
            if not self.alive:
                return GripperReply(False, self._width, f"gripper {op}: the gripper worker exited (code "
                                    f"{self.proc.returncode}); call recover() to restart it")
            req_id = self._next_id
            self._next_id += 1
            with self._replied:
                self._reply = None
                try:
                    self._to_worker.write(json.dumps({"id": req_id, "op": op, "args": list(args)}) + "\n")
                    self._to_worker.flush()
                except OSError as exc:
                    return GripperReply(False, self._width, f"gripper {op}: the gripper worker is gone ({exc})")
                deadline = time.monotonic() + self.timeout_s
                while (self._reply is None or self._reply.get("reply") != req_id) and self.alive:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        return GripperReply(False, self._width, f"gripper {op}: no answer within {self.timeout_s:g} s")
                    self._replied.wait(min(left, 0.5))
                reply = self._reply
            if reply is None or reply.get("reply") != req_id:
                return GripperReply(False, self._width, f"gripper {op}: the gripper worker exited while "
                                    "working; call recover() to restart it")
            return GripperReply(bool(reply["ok"]), self._width, str(reply.get("reason", "")))

    def homing(self) -> GripperReply:
        return self._call("homing")

    def move(self, width: float, speed: float) -> GripperReply:
        bad = self._check(width, speed)
        return GripperReply(False, self._width, bad) if bad else self._call("move", width, speed)

    def grasp(self, width: float, speed: float, force: float, epsilon_inner: float, epsilon_outer: float) -> GripperReply:
        bad = self._check(width, speed)
        if not bad and not (np.isfinite(force) and force > 0):
            bad = f"force {force} N is not a positive number"
        if not bad and not (epsilon_inner >= 0 and epsilon_outer >= 0):
            bad = f"epsilon_inner {epsilon_inner} m and epsilon_outer {epsilon_outer} m must be >= 0"
        if bad:
            return GripperReply(False, self._width, bad)
        return self._call("grasp", width, speed, force, epsilon_inner, epsilon_outer)

    def width(self) -> float:
        return self._width

    def _check(self, width: float, speed: float) -> str:
        if not (np.isfinite(width) and 0.0 <= width <= self.max_width):
            return f"width {width} m is outside [0, {self.max_width:g}] m"
        if not (np.isfinite(speed) and speed > 0):
            return f"speed {speed} m/s is not a positive number"
        return ""


def gripper_worker(package: str, ip: str) -> int:
    """The gripper process: JSON lines in (commands) and out (replies, the hand's width), until stdin closes."""
    franka = import_pylibfranka() if package == "pylibfranka" else import_panda_py()
    out = threading.Lock()

    def send(**msg: Any) -> None:
        with out:
            sys.stdout.write(json.dumps(msg) + "\n")
            sys.stdout.flush()

    try:
        handle = franka.Gripper(ip)
        st = handle.read_once()
    except Exception as exc:
        send(fatal=_message(exc))
        return 1
    send(ready=True, width=st.width, max_width=st.max_width)
    stop = threading.Event()

    def poll() -> None:
        last = None
        while not stop.is_set():
            try:
                st = handle.read_once()  # at the hand's own rate
            except Exception:
                stop.wait(0.5)
                continue
            if last is None or abs(st.width - last) > 1e-5:
                last = st.width
                send(width=st.width, max_width=st.max_width)

    threading.Thread(target=poll, name="gripper-poll", daemon=True).start()
    ops = {"homing": handle.homing, "move": handle.move, "grasp": handle.grasp}
    failed = {"homing": "homing did not complete; check that nothing blocks the fingers",
              "move": "the fingers did not reach the width; something blocks them (use grasp to hold an object)",
              "grasp": "no object grasped: the fingers stopped outside [width - epsilon_inner, width + epsilon_outer]"}
    for line in sys.stdin:
        req: dict[str, Any] = {}
        try:
            req = json.loads(line)
            ok = bool(ops[req["op"]](*req.get("args", [])))
            reason = "" if ok else failed[req["op"]]
        except Exception as exc:  # a refused command (CommandException), a lost hand (NetworkException)
            ok, reason = False, f"gripper {req.get('op', line.strip()[:40])}: {_message(exc)}"
        try:
            width = handle.read_once().width
        except Exception:
            width = float("nan")
        send(reply=req.get("id", 0), ok=ok, width=width, reason=reason)
    stop.set()
    return 0
