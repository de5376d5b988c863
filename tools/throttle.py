"""Run a command as if on a slower machine: a CPU quota in a cgroup of its own.

    python -m vilc.tools.throttle --cpus 0.5 -- pytest -m realtime

A 2-core machine that is 4× slower has the throughput of half of one of today's cores, so
``--cpus 0.5`` gives the command (all its processes and threads) 1 ms of CPU in every 2 ms. The kernel's
CFS bandwidth control enforces it over the shortest period it allows (1 ms of quota, so 1/cpus ms), not
its default 100 ms: a 1 kHz loop sees stalls of a tick or two, as on a virtual machine whose host is
busy (steal time), rather than 100 ms ones. It needs root and a cgroup ``cpu`` controller (v1 or v2);
the cgroup is named after this process and removed when the command ends.

SCHED_FIFO threads (the realtime loop's, where the server may raise it) are not held by the CFS quota:
under cgroup v1 the cgroup gets an RT budget of the same share of each CPU (``cpus`` / cores) over the
same period, on top of the quota, so a FIFO loop is granted in here as on the machine itself. Under
cgroup v2 (no RT group budget) the loop falls back to ``nice`` and the long spin.

The emulation is of throughput only: caches, memory bandwidth and Zenoh's own threads scale with the
quota, not separately, so it is a sanity check of the suite's rate tests, not a prediction of a given
machine's figures.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

MIN_US = 1000  # the kernel's smallest CFS period and quota: one tick


class ThrottleError(RuntimeError):
    pass


class CpuQuota:
    """A cgroup whose processes share ``cpus`` CPUs' worth of time (``cpus`` may be below 1)."""

    def __init__(self, cpus: float, name: str | None = None, root: Path = Path("/sys/fs/cgroup")) -> None:
        if not 0.01 <= cpus <= os.cpu_count():
            raise ThrottleError(f"cpus: {cpus} is outside [0.01, {os.cpu_count()}] (this machine's cores)")
        self.cpus = cpus
        self.rt_share = 0.0  # of each CPU, for SCHED_FIFO threads (cgroup v1 with RT group scheduling)
        self.name = name or f"vilc-throttle-{os.getpid()}"
        period = max(MIN_US, round(MIN_US / cpus))
        quota = max(MIN_US, round(cpus * period))
        v1 = root / "cpu"
        if (v1 / "cpu.cfs_quota_us").exists():
            self.path = v1 / self.name
            self._files = {"cpu.cfs_period_us": str(period), "cpu.cfs_quota_us": str(quota)}
            if (v1 / "cpu.rt_runtime_us").exists():  # an RT budget, so a SCHED_FIFO loop thread is granted in here too
                self.rt_share = min(0.95, cpus / (os.cpu_count() or 1))
                self._files |= {"cpu.rt_period_us": str(period), "cpu.rt_runtime_us": str(round(self.rt_share * period))}
            self._procs = "cgroup.procs"
        elif (root / "cgroup.controllers").exists() and "cpu" in (root / "cgroup.controllers").read_text().split():
            self.path = root / self.name
            self._files = {"cpu.max": f"{quota} {period}"}
            self._procs = "cgroup.procs"
        else:
            raise ThrottleError(f"no cgroup cpu controller under {root}: mount one (cgroup v1 'cpu' or v2 with "
                                "'cpu' enabled) to emulate a slower machine")

    def __enter__(self) -> CpuQuota:
        try:
            self.path.mkdir()
            for f, v in self._files.items():
                (self.path / f).write_text(v)
        except PermissionError as e:
            self._remove()
            raise ThrottleError(f"making the cgroup {self.path} needs root ({e.strerror})") from e
        except OSError:
            self._remove()
            raise
        return self

    def add(self, pid: int) -> None:
        (self.path / self._procs).write_text(str(pid))

    def command(self, cmd: list[str]) -> list[str]:
        """``cmd`` wrapped so that it joins this cgroup before it starts (and so does all it starts)."""
        return ["/bin/sh", "-c", 'echo $$ > "$0" && exec "$@"', str(self.path / self._procs), *cmd]

    def _remove(self) -> None:
        if not self.path.exists():
            return
        parent = self.path.parent / self._procs
        for pid in (self.path / self._procs).read_text().split():  # leftovers go back to the parent
            try:
                parent.write_text(pid)
            except OSError:
                pass  # already exited
        self.path.rmdir()

    def __exit__(self, *exc) -> None:
        self._remove()


def run(cmd: list[str], cpus: float) -> int:
    """Run ``cmd`` inside a fresh quota; returns its exit code."""
    with CpuQuota(cpus) as q:
        proc = subprocess.Popen(q.command(cmd))
        try:
            return proc.wait()
        except KeyboardInterrupt:
            proc.terminate()
            return proc.wait()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m vilc.tools.throttle", description=__doc__.split("\n\n")[0])
    p.add_argument("--cpus", type=float, default=0.5, help="CPUs' worth of time for the command (default 0.5: a "
                   "2-core machine 4x slower than one core here)")
    p.add_argument("cmd", nargs=argparse.REMAINDER, help="-- the command and its arguments")
    a = p.parse_args(argv)
    cmd = a.cmd[1:] if a.cmd[:1] == ["--"] else a.cmd
    if not cmd:
        p.error("no command given (put it after --)")
    try:
        return run(cmd, a.cpus)
    except ThrottleError as e:
        print(f"throttle: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
