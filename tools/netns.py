"""Two hosts on one machine: two network namespaces joined by a veth pair, for tests of the two-machine setup.

>>> with TwoHosts() as hosts:                                   # needs root (ip netns add)
...     server = hosts.popen("a", [sys.executable, "-m", "vilc.server.daemon", "--listen", f"tls/{hosts.addr_a}:7447", ...])
...     out = hosts.run("b", [sys.executable, "-c", client_code], timeout=60)
...     hosts.cut()                                             # the cable is pulled ...
...     hosts.restore()                                         # ... and plugged back in
...     hosts.silence("b")                                      # host B goes silent, its link up ...
...     hosts.unsilence("b")                                    # ... and speaks again

Measured with two raw Zenoh sessions (1 s link lease, keep-alive every 250 ms), from the fault to the other
side's liveliness token vanishing: link cut 0.98 s on both sides; silenced host 1.0 s on the other side.

:class:`RouterLab` is the whole two-machine setup on top of it: certificates, ``vilc-server --router`` on
host A, client scripts on host B that report a JSON result.

Host A has ``10.213.<pid % 250>.1/24`` on its veth end, host B ``.2``; both have their loopback up and no
other interface, so nothing ever leaves the namespaces. The names carry the test process's pid and a
counter (``vilc<pid>n<i>a`` / ``...b``); every process started here is killed by its pid, and both
namespaces are deleted by name (which removes the veth pair) on :meth:`close`, also after a failure.
"""

from __future__ import annotations

import itertools
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_counter = itertools.count()


def unavailable() -> str | None:
    """Why two namespaces cannot be made here (None when they can): ``ip`` missing or ``ip netns add`` refused."""
    if shutil.which("ip") is None:
        return "the `ip` command (iproute2) is not installed"
    probe = f"vilcprobe{os.getpid()}"
    out = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if out.returncode != 0:
        return f"`ip netns add` is not permitted here (needs root / CAP_SYS_ADMIN): {out.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


def _ip(*args: str) -> None:
    out = subprocess.run(["ip", *args], capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)} failed: {out.stderr.strip()}")


class TwoHosts:
    """Namespaces ``a`` (``addr_a``) and ``b`` (``addr_b``) joined by veth ``veth_a`` / ``veth_b``."""

    def __init__(self, log_dir: str | os.PathLike | None = None) -> None:
        pid, i = os.getpid(), next(_counter)
        self.name = f"vilc{pid}n{i}"
        self.ns = {"a": f"{self.name}a", "b": f"{self.name}b"}
        # interface names are at most 15 characters
        self.veth = {"a": f"v{pid % 10**7}x{i % 100}a", "b": f"v{pid % 10**7}x{i % 100}b"}
        net = f"10.213.{pid % 250}"
        self.addr = {"a": f"{net}.1", "b": f"{net}.2"}
        self.log_dir = Path(log_dir) if log_dir else Path(tempfile.mkdtemp(prefix=f"{self.name}-"))
        self._procs: list[subprocess.Popen] = []
        self._logs: list = []
        try:
            self._create()
        except BaseException:
            self.close()
            raise

    @property
    def addr_a(self) -> str:
        return self.addr["a"]

    @property
    def addr_b(self) -> str:
        return self.addr["b"]

    def _create(self) -> None:
        for side in "ab":
            _ip("netns", "add", self.ns[side])
        _ip("link", "add", self.veth["a"], "netns", self.ns["a"], "type", "veth", "peer", "name", self.veth["b"],
            "netns", self.ns["b"])
        for side in "ab":
            _ip("-n", self.ns[side], "addr", "add", f"{self.addr[side]}/24", "dev", self.veth[side])
            _ip("-n", self.ns[side], "link", "set", self.veth[side], "up")
            _ip("-n", self.ns[side], "link", "set", "lo", "up")
        self.wait_up()

    def link_up(self, side: str) -> bool:
        """Whether veth ``side`` has carrier (operational state UP)."""
        out = subprocess.run(["ip", "-n", self.ns[side], "-o", "link", "show", "dev", self.veth[side]],
                             capture_output=True, text=True).stdout
        return "state UP" in out

    def wait_up(self, timeout: float = 10.0) -> None:
        """Wait until both ends have carrier (a veth end takes up to a second to come up)."""
        deadline = time.monotonic() + timeout
        while not (self.link_up("a") and self.link_up("b")):
            if time.monotonic() > deadline:
                raise RuntimeError(f"veth pair {self.veth['a']}/{self.veth['b']} did not come up within {timeout:g} s")
            time.sleep(0.05)

    # ------------------------------------------------------------------ processes
    def command(self, side: str, argv: list[str]) -> list[str]:
        """``argv`` run in namespace ``side`` (``ip netns exec`` execs it: the process's pid is argv's)."""
        return ["ip", "netns", "exec", self.ns[side], *argv]

    def popen(self, side: str, argv: list[str], log_name: str | None = None, **kw) -> subprocess.Popen:
        """Start ``argv`` in namespace ``side``, its output in ``log_dir/<log_name>.log``; killed on close."""
        log_path = self.log_dir / f"{log_name or Path(argv[0]).name}-{len(self._procs)}.log"
        log = open(log_path, "w")
        self._logs.append(log)
        env = dict(os.environ)
        env.setdefault("MUJOCO_GL", "egl")
        proc = subprocess.Popen(self.command(side, argv), stdout=log, stderr=subprocess.STDOUT,
                                env={**env, **kw.pop("env", {})}, **kw)
        proc.log_path = log_path  # type: ignore[attr-defined]
        self._procs.append(proc)
        return proc

    def run(self, side: str, argv: list[str], timeout: float, env: dict | None = None) -> subprocess.CompletedProcess:
        """Run ``argv`` in namespace ``side`` to its end (killed after ``timeout`` s); output captured as text."""
        proc = subprocess.Popen(self.command(side, argv), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env={**os.environ, **(env or {})})
        self._procs.append(proc)
        try:
            out, err = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
            raise TimeoutError(f"{argv[:3]} in namespace {side} ran over {timeout:g} s; stdout:\n{out[-3000:]}\n"
                               f"stderr:\n{err[-3000:]}") from None
        return subprocess.CompletedProcess(argv, proc.returncode, out, err)

    def python(self, side: str, code: str, timeout: float, env: dict | None = None) -> dict:
        """Run Python ``code`` in namespace ``side``; it reports by printing ``RESULT <json>`` (see
        :data:`RESULT`), which is returned decoded. AssertionError with its output if it printed none."""
        proc = self.run(side, [sys.executable, "-c", code], timeout=timeout, env=env)
        for line in proc.stdout.splitlines():
            if line.startswith("RESULT "):
                return json.loads(line[len("RESULT "):])
        raise AssertionError(f"the script in namespace {side} printed no result (exit {proc.returncode});\n"
                             f"stdout:\n{proc.stdout[-3000:]}\nstderr:\n{proc.stderr[-3000:]}")

    @staticmethod
    def wait_for_line(proc: subprocess.Popen, text: str, timeout: float) -> None:
        """Wait until ``text`` shows in the output of a :meth:`popen` process (RuntimeError with the log if not)."""
        deadline = time.monotonic() + timeout
        path: Path = proc.log_path  # type: ignore[attr-defined]
        while time.monotonic() < deadline:
            if text in path.read_text(errors="replace"):
                return
            if proc.poll() is not None:
                break
            time.sleep(0.1)
        raise RuntimeError(f"{text!r} did not show within {timeout:g} s (exit code {proc.poll()}); "
                           f"log {path}:\n{path.read_text(errors='replace')[-3000:]}")

    # ------------------------------------------------------------------ the cable
    def cut(self, side: str = "a") -> None:
        """Pull the cable: veth ``side`` down (both ends lose carrier; nothing passes, nothing is reset)."""
        _ip("-n", self.ns[side], "link", "set", self.veth[side], "down")

    def restore(self, side: str = "a") -> None:
        """Plug it back in (the address stays on a downed link; its route comes back with the link); returns
        when both ends have carrier again."""
        _ip("-n", self.ns[side], "link", "set", self.veth[side], "up")
        self.wait_up()

    def silence(self, side: str = "a") -> None:
        """A silent host: ``side`` drops everything it would send to the other host (a blackhole route to the
        other's address) while the link stays up, so the other side sees nothing at all: only Zenoh's link
        lease notices."""
        other = "b" if side == "a" else "a"
        _ip("-n", self.ns[side], "route", "add", "blackhole", f"{self.addr[other]}/32")

    def unsilence(self, side: str = "a") -> None:
        """Let ``side``'s packets out again."""
        other = "b" if side == "a" else "a"
        _ip("-n", self.ns[side], "route", "del", "blackhole", f"{self.addr[other]}/32")

    # ------------------------------------------------------------------ teardown
    def close(self) -> None:
        """Kill this object's processes (by pid) and delete both namespaces (by name; the veth pair goes too)."""
        for proc in self._procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in self._procs:
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        for log in self._logs:
            log.close()
        for side in "ab":
            subprocess.run(["ip", "netns", "del", self.ns[side]], capture_output=True)

    def __enter__(self) -> "TwoHosts":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


#: how a :meth:`TwoHosts.python` script reports: ``result({"key": value})`` prints its RESULT line
RESULT = """
import json as _json
def result(out):
    print("RESULT " + _json.dumps(out), flush=True)
"""


class RouterLab:
    """The two-machine setup on two hosts: the lab's certificates in ``folder`` (the server's SAN is host A's
    address; a commander ``alice``, a viewer ``bob``), and ``vilc-server --router`` on host A with the local
    endpoint ``tcp/127.0.0.1:PORT``, ``tls/<A>:PORT`` and ``quic/<A>:PORT+1``. Client scripts run on host B
    (:meth:`python`). :meth:`close` stops the server and removes the namespaces."""

    PORT = 7447

    def __init__(self, folder: str | os.PathLike, clock: str = "realtime", extra: list[str] | None = None,
                 startup_timeout: float = 90.0) -> None:
        from vilc.tools import certs

        self.folder = Path(folder)
        self.hosts = TwoHosts(log_dir=self.folder)
        try:
            certs.make_server(self.folder, [self.hosts.addr_a], force=True)
            for role, person in (("commander", "alice"), ("viewer", "bob")):
                certs.make_client(self.folder, role, person, force=True)
            self.server = self.hosts.popen("a", [
                sys.executable, "-m", "vilc.server.daemon", "--router", "--tls-dir", str(self.folder / "server"),
                "--listen", f"tcp/127.0.0.1:{self.PORT}", "--listen", self.endpoint("tls"),
                "--listen", self.endpoint("quic"), "--clock", clock, "--log-level", "warning", *(extra or [])],
                log_name="vilc-server")
            self.hosts.wait_for_line(self.server, "vilc-server ready", timeout=startup_timeout)
        except BaseException:
            self.hosts.close()
            raise

    def endpoint(self, proto: str = "tls") -> str:
        """Host A's network endpoint for ``proto`` (tls, quic; tcp: a port nothing listens on in plain tcp)."""
        return f"{proto}/{self.hosts.addr_a}:{self.PORT + 1 if proto == 'quic' else self.PORT}"

    @property
    def local_endpoint(self) -> str:
        """The server's loopback endpoint, for scripts on host A."""
        return f"tcp/127.0.0.1:{self.PORT}"

    def tls_dir(self, who: str) -> Path:
        """``commander-alice``, ``viewer-bob`` or ``server``: a certificate folder."""
        return self.folder / who

    def python(self, code: str, side: str = "b", timeout: float = 90.0, env: dict | None = None) -> dict:
        """Run ``code`` (with :data:`RESULT`'s ``result()`` defined) on host ``side``; returns what it reported.
        ``VILC_TLS_DIR`` is cleared unless ``env`` sets it."""
        return self.hosts.python(side, RESULT + code, timeout, env={"VILC_TLS_DIR": "", **(env or {})})

    def server_alive(self) -> bool:
        return self.server.poll() is None

    def close(self) -> None:
        self.hosts.close()

    def __enter__(self) -> "RouterLab":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
