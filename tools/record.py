"""``vilc record``: a robot's telemetry to an MCAP file, for a time or until Ctrl-C."""

from __future__ import annotations

import signal
import sys
import threading

from vilc.client import Arm
from vilc.client.errors import VilcError
from vilc.client.recorder import RecorderError


def run(out: str, duration: float | None, robot: str, connect: str, compression: str) -> int:
    done = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: done.set())
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    try:
        with Arm(robot, connect=connect) as arm:
            rec = arm.record(out, compression=compression)
            print(f"recording {robot} from {connect} to {out}" + (f" for {duration:g} s" if duration else
                  " (Ctrl-C to stop)"), flush=True)
            done.wait(duration)
            summary = rec.stop()
            print(summary, flush=True)
            return 1 if summary.error else 0
    except (RecorderError, VilcError) as exc:
        print(f"vilc record: {exc}", file=sys.stderr)
        return 2
