"""The README's pictures of ``vilc view``, from a real browser: the arm pressing a Duplo brick home
under a streamed impedance whose lateral stiffness drops in contact, so the ellipsoid shrinks.

    python -m vilc.tools.view.pictures docs/        # writes view_approach.png and view_contact.png

A lockstep server with the Duplo scene; this script holds the simulator's clock, so each picture shows
exactly the state it names (the page draws the last state while the clock waits).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from vilc.client import Arm, Sim
from vilc.tools.duplo.pipeline import Task
from vilc.tools.embedded import EmbeddedServer
from vilc.tools.view import browser

FREE = [1500.0] * 3 + [60.0] * 3  # [N/m], [Nm/rad] in free space: a round ellipsoid
CONTACT = [250.0, 250.0, 800.0] + [60.0] * 3  # in contact: compliant sideways, pressing down
CONTACT_N = 3.0  # |f_ext| that counts as contact [N]
PRESS_M = 0.03  # the goal below the seat (the thesis's 3 cm)
SPEED = 0.02  # descent [m/s]


def _wait_drawn(d, seq: int, timeout: float = 60.0) -> None:
    browser.wait_for(d, f"parseInt(document.getElementById('vilc-stamp').dataset.seq) >= {seq}", timeout,
                     f"the page showing tick {seq}")
    time.sleep(4.0)  # a few software-rendered frames (and the plots' 10 Hz update) after it


def make(out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    shots = []
    # the clock stays held while the page catches up (a software-rendered page takes seconds a frame here)
    with EmbeddedServer(clock="lockstep", scene="duplo", extra=["--set", "step_lease_s=300"]) as server, Arm(connect=server.endpoint) as arm, \
            Sim(connect=server.endpoint) as sim:
        task = Task.from_sim(arm, sim)
        above = task.goal.copy()
        above[2, 3] += 0.03
        arm.goto_pose(above, duration=2.0)
        log = Path(tempfile.mkstemp(prefix="vilc-view-pictures-", suffix=".log")[1])
        proc, url = browser.start_view(["--connect", server.endpoint, "--port", "0", "--camera", "closeup"], log)
        d = browser.driver(1400, 900)
        try:
            browser.open_page(d, url)
            browser.dismiss_notifications(d)
            with sim.lockstep(arm) as clock, arm.start_impedance_stream(stiffness=FREE, timeout_s=0.5) as stream:
                z0, t, contact_at, took = above[2, 3], 0.0, None, []
                while t < 4.5:
                    T = above.copy()
                    T[2, 3] = max(z0 - SPEED * t, task.goal[2, 3] - PRESS_M)
                    s = arm.state
                    force = float(np.linalg.norm(s.O_F_ext_hat_K[:3]))
                    if contact_at is None and force > CONTACT_N:
                        contact_at = t
                    stream.send(T, stiffness=FREE if contact_at is None else CONTACT)
                    clock.step(10)
                    t += 0.01
                    if not took and t >= 0.6:  # descending, before contact
                        _wait_drawn(d, arm.state.seq)
                        shots.append(out / "view_approach.png")
                        browser.screenshot(d, shots[-1])
                        took.append(t)
                    if contact_at is not None and len(took) == 1 and t >= contact_at + 0.6:
                        _wait_drawn(d, arm.state.seq)
                        shots.append(out / "view_contact.png")
                        browser.screenshot(d, shots[-1])
                        took.append(t)
                        break
            assert len(shots) == 2, f"no contact within {t:.1f} s of the descent"
        finally:
            d.quit()
            browser.stop_view(proc)
    return shots


if __name__ == "__main__":
    for p in make(Path(sys.argv[1] if len(sys.argv) > 1 else "docs")):
        print(p)
