"""franky-sim, an FR3 simulated in MuJoCo that speaks libfranka's network protocol, on one loopback address.

``python -m vilc.tools.franky_launcher 127.0.0.2`` serves the simulator on that address until SIGTERM. Every
socket of the simulator is bound to it (franky-sim itself binds its UDP socket to 0.0.0.0), and it can
fake a reflex: SIGUSR1 aborts the running motion as the robot does (MoveStatus kReflexAborted, robot mode
Reflex, error "joint_reflex") until automatic error recovery.

libfranka's command port is fixed (1337, the gripper's 1338): one loopback address per simulator
(127.0.0.2, 127.0.0.3, ...). libfranka binds its own UDP socket to 0.0.0.0, so whatever talks to the
simulator should run in a private network namespace: :func:`unshare_cmd` is the command prefix that
makes one, :func:`loopback_up` brings its loopback up, :func:`in_private_netns` tells whether this
process is in one.

This module imports the third-party ``franky_sim`` package (the robot side), never ``vilc.server``.
"""

from __future__ import annotations

import fcntl
import importlib.util
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: franky-sim's start posture [rad] (franky_sim.DEFAULT_INITIAL_JOINT_POS)
START_Q = (0.0, 0.0, 0.0, -1.57, 0.0, 1.57, 0.785)
INSTALL_HINT = "pip install pylibfranka franky-sim (or: pip install 'vilc[test]')"


def missing_packages() -> list[str]:
    """The robot-side packages the franky-sim runs need and this interpreter lacks (empty: all there)."""
    return [name for name in ("pylibfranka", "franky_sim") if importlib.util.find_spec(name) is None]


# =========================================================================== network namespaces
def loopback_up() -> None:
    """Bring ``lo`` up (a new network namespace has it down): SIOCGIFFLAGS / SIOCSIFFLAGS with IFF_UP."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        ifr = struct.pack("16sh14s", b"lo", 0, b"")
        flags = struct.unpack("16sh14s", fcntl.ioctl(s, 0x8913, ifr))[1]
        fcntl.ioctl(s, 0x8914, struct.pack("16sh14s", b"lo", flags | 1, b""))


def in_private_netns() -> bool:
    """True when this process sees no network interface but the loopback (as inside ``unshare --net``)."""
    return [name for _, name in socket.if_nameindex()] == ["lo"]


def unshare_cmd() -> list[str] | None:
    """The command prefix that runs a program in a new network namespace (root, or an unprivileged user
    namespace with ``--map-root-user``); None where neither is permitted or ``unshare`` is missing."""
    exe = shutil.which("unshare")
    if exe is None:
        return None
    for cmd in ([exe, "--net"], [exe, "--net", "--map-root-user"]):
        if subprocess.run([*cmd, "true"], capture_output=True).returncode == 0:
            return cmd
    return None


# =========================================================================== the simulator
def _bind_everything_to(host: str) -> None:
    """Make every later bind to 0.0.0.0 (or "") bind to ``host`` instead, in this process."""
    bind = socket.socket.bind

    def loopback_bind(self, address):
        if isinstance(address, tuple) and address and address[0] in ("", "0.0.0.0"):
            address = (host, *address[1:])
        return bind(self, address)

    socket.socket.bind = loopback_bind  # franky-sim binds its UDP socket to 0.0.0.0


def serve_franky_sim(host: str) -> None:
    """franky-sim's MuJoCo FR3 on ``host`` only, with a fake reflex on SIGUSR1; runs until SIGTERM."""
    _bind_everything_to(host)
    import franky_sim
    from franky_sim.franka_robot_protocol import (AutomaticErrorRecoveryCommand, MoveCommand, MoveStatus,
                                                  RobotCommand, RobotMode)
    from franky_sim.franka_server import BaseCommand
    from franky_sim.mujoco_simulator import MujocoSimulator

    reflex = {"pending": False, "active": False}
    running = [True]
    signal.signal(signal.SIGUSR1, lambda *_: reflex.__setitem__("pending", True))
    signal.signal(signal.SIGTERM, lambda *_: running.__setitem__(0, False))
    recover, move = AutomaticErrorRecoveryCommand.handle, MoveCommand.handle

    def on_recover(cmd, server):
        reflex["active"] = False
        recover(cmd, server)

    def on_move(cmd, server):  # a robot in reflex refuses motions until it is recovered
        if reflex["active"]:
            cmd.reply(MoveStatus.kCommandRejectedDueToActivatedSafetyFunctions)
            return
        move(cmd, server)

    AutomaticErrorRecoveryCommand.handle, MoveCommand.handle = on_recover, on_move
    joint_reflex = tuple(i == 6 for i in range(41))  # libfranka's Errors: index 6 is joint_reflex
    with MujocoSimulator(enable_visualization=False) as sim:
        sim.add_robot()
        with franky_sim.SimulationServer(sim, hostname_candidates=[host]) as server:
            rs = server.robot_servers[0]

            def state_bytes() -> bytes:
                st = rs.robot_state
                if reflex["active"]:
                    st = st.replace(robot_mode=RobotMode.kReflex, errors=joint_reflex, reflex_reason=joint_reflex)
                return st.pack_state()

            rs._get_state_bytes = state_bytes
            print(f"franky-sim serving on {rs.hostname}", flush=True)
            while running[0]:
                if reflex["pending"]:
                    reflex["pending"] = False
                    motion = rs.current_motion_id
                    if motion:
                        reflex["active"] = True
                        rs.stop_motion(send_preemption_signal=False)
                        BaseCommand.send_response(rs._tcp_socket, RobotCommand.kMove, motion, MoveStatus.kReflexAborted)
                server.run_once()


class FrankySim:
    """A franky-sim process (``python -m vilc.tools.franky_launcher HOST``) on one loopback address, stopped by
    its own PID; its output goes to ``log_dir/franky-sim-HOST.log`` (a temporary folder by default)."""

    def __init__(self, host: str, log_dir: Path | str | None = None, startup_timeout: float = 60.0) -> None:
        self.host = host
        self.startup_timeout = startup_timeout  # [s]
        folder = Path(log_dir) if log_dir is not None else Path(tempfile.mkdtemp(prefix="vilc-franky-sim-"))
        self.log_path = folder / f"franky-sim-{host}.log"
        self.start()

    def start(self) -> None:
        """Start the process and wait until it serves (raises RuntimeError with its log if it does not)."""
        self._log = open(self.log_path, "a")
        # cwd: the log's folder, so that nothing in the caller's working directory shadows an import
        self.proc = subprocess.Popen([sys.executable, "-m", "vilc.tools.franky_launcher", self.host], stdout=self._log,
                                     stderr=subprocess.STDOUT, cwd=self.log_path.parent)
        deadline = time.monotonic() + self.startup_timeout
        while time.monotonic() < deadline:
            if f"serving on {self.host}" in self.log():
                return
            if self.proc.poll() is not None:
                break
            time.sleep(0.1)
        self.stop()
        raise RuntimeError(f"franky-sim did not come up on {self.host} (is {self.host} on an interface that is up? "
                           f"inside `unshare --net` call loopback_up() first); its log:\n{self.log()[-3000:]}")

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def reflex(self) -> None:
        """Fake a reflex: the running motion is aborted until automatic error recovery."""
        os.kill(self.proc.pid, signal.SIGUSR1)

    def kill(self) -> None:
        """Kill it at once (a lost connection, as far as libfranka can tell)."""
        self.proc.kill()
        self.proc.wait(10)
        self._log.close()

    def stop(self) -> None:
        """SIGTERM, then SIGKILL after 10 s."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._log.close()

    def __enter__(self) -> "FrankySim":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1 or args[0].startswith("-"):
        print("usage: python -m vilc.tools.franky_launcher HOST   (a loopback address such as 127.0.0.2; "
              "SIGUSR1 fakes a reflex, SIGTERM stops it)", file=sys.stderr)
        return 2
    serve_franky_sim(args[0])
    return 0


if __name__ == "__main__":
    sys.exit(main())
