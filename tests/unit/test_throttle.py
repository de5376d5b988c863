"""The slow-machine emulator: a CPU quota that a command and its children cannot exceed."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
from vilc.tools.throttle import CpuQuota, ThrottleError, main

BUSY = ("import time\n"
        "t, c = time.perf_counter(), time.process_time()\n"
        "while time.perf_counter() - t < 1.0: pass\n"
        "print((time.process_time() - c) / (time.perf_counter() - t))\n")
CAN_THROTTLE = os.geteuid() == 0 and (Path("/sys/fs/cgroup/cpu/cpu.cfs_quota_us").exists()
                                      or Path("/sys/fs/cgroup/cgroup.controllers").exists())


def test_a_quota_outside_the_machine_is_refused_naming_the_field():
    with pytest.raises(ThrottleError, match=r"cpus: 0.001 is outside"):
        CpuQuota(0.001)
    with pytest.raises(ThrottleError, match="cpus: 1000"):
        CpuQuota(1000)


def test_no_command_is_an_error(capsys):
    with pytest.raises(SystemExit):
        main(["--cpus", "0.5"])
    assert "no command given" in capsys.readouterr().err


@pytest.mark.skipif(not CAN_THROTTLE, reason="needs root and a cgroup cpu controller")
def test_a_busy_child_gets_no_more_than_its_quota_and_the_cgroup_is_removed():
    with CpuQuota(0.25) as q:
        out = subprocess.run(q.command([sys.executable, "-c", BUSY]), capture_output=True, text=True, check=True,
                             timeout=30).stdout
        path = q.path
    share = float(out)
    assert share < 0.35, share  # a free core would give it ~1.0
    assert share > 0.05, share
    assert not path.exists()
