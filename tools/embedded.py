"""Start and stop a ``vilc-server`` process on a free loopback port (the embedded default)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from vilc.client import Arm
from vilc.client.errors import ServerGone


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class EmbeddedServer:
    """A ``vilc-server`` subprocess; a context manager that stops it (by its own PID) on exit."""

    def __init__(self, *, clock: str = "lockstep", robot: str = "panda", scene: str = "table", seed: int = 0,
                 extra: list[str] | None = None, log_path: str | Path | None = None, startup_timeout: float = 60.0) -> None:
        self.robot = robot
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        args = [sys.executable, "-m", "vilc.server.daemon", "--robot", robot, "--clock", clock, "--listen", self.endpoint,
                "--scene", scene, "--seed", str(seed), "--log-level", "warning", *(extra or [])]
        self.log_path = Path(log_path) if log_path else Path(tempfile.mkstemp(prefix="vilc-server-", suffix=".log")[1])
        self._log = open(self.log_path, "w")
        env = dict(os.environ)
        env.setdefault("MUJOCO_GL", "egl")
        self.proc = subprocess.Popen(args, stdout=self._log, stderr=subprocess.STDOUT, env=env)
        try:
            self._wait_ready(startup_timeout)
        except BaseException:  # whatever went wrong (a probe's error, Ctrl-C), the process is not left behind
            self.stop()
            raise

    def _wait_ready(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise ServerGone(f"vilc-server exited with code {self.proc.returncode} while starting; "
                                 f"its log ({self.log_path}):\n{self.log()[-3000:]}")
            try:
                Arm(self.robot, self.endpoint, timeout=1.0).close()
                return
            except ServerGone:
                continue
        self.stop()
        raise ServerGone(f"vilc-server did not come up within {timeout:g} s; log: {self.log_path}")

    def log(self) -> str:
        """The server's log so far (after :meth:`stop` too: the file outlives the process)."""
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
        self._log.close()
        return self.proc.returncode

    def __enter__(self) -> "EmbeddedServer":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
