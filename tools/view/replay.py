"""``vilc view run.mcap``: a recording played back on the same page, drawn by the same code as a live
server, with a timeline, pause and speed."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np
import viser
from vilc.client.recording import load
from vilc.client.state import reason_name, skill_state_name
from vilc.protocol import common_pb2
from vilc.tools.view import drawing
from vilc.tools.view.scene import ArmScene, duplo_bodies

SPEEDS = ("0.1", "0.25", "0.5", "1", "2", "4")


class Replay:
    """A recording on a page. ``t`` [s] is the time from the recording's first state; :meth:`seek` shows
    the state recorded at (or just before) a time; :meth:`run` plays it at the chosen speed."""

    def __init__(self, path: str | Path, host: str = "127.0.0.1", port: int = 8080, rate_hz: float = 30.0,
                 camera: str = "cell") -> None:
        self.rec = load(path)
        cols = self.rec.state
        if cols["seq"].size == 0:
            raise ValueError(f"{path}: the recording holds no state")
        self.cols = cols
        self.t0 = float(cols["time"][0])
        self.duration = float(cols["time"][-1]) - self.t0
        meta = self.rec.metadata.get("vilc.server", {})
        config = json.loads(meta.get("config", "{}") or "{}")
        robot = meta.get("robot", "panda")
        duplo = config.get("mujoco", {}).get("scene") == "duplo"
        self.rate_hz = rate_hz
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.url = f"http://{host}:{self.server.get_port()}"
        self.scene = ArmScene(self.server, robot, duplo, camera)
        self._names = {s.skill_id: s.name for s in self.rec.statuses}
        running = (common_pb2.SKILL_RUNNING, common_pb2.SKILL_STATE_UNSPECIFIED)
        self._ends = [(s.end_seq, s) for s in self.rec.statuses if s.state not in running]
        gui = self.server.gui
        with gui.add_folder("replay"):
            self.timeline = gui.add_slider("time [s]", min=0.0, max=max(self.duration, 1e-3), step=0.001,
                                           initial_value=0.0)
            self.playing = gui.add_checkbox("play", initial_value=True)
            self.speed = gui.add_dropdown("speed", options=SPEEDS, initial_value="1")
            gui.add_markdown(f"`{Path(path).name}`: {cols['seq'].size} states, {self.duration:.2f} s")
        self._seeking = False
        self.timeline.on_update(lambda _e: None if self._seeking else self.seek(float(self.timeline.value)))
        self._stop = threading.Event()
        self.index = -1

    def index_at(self, t: float) -> int:
        """The row recorded at or just before ``t`` [s from the first state]."""
        return int(np.clip(np.searchsorted(self.cols["time"], self.t0 + t, side="right") - 1, 0, self.cols["seq"].size - 1))

    def seek(self, t: float) -> int:
        """Show the state recorded at ``t``; the plots show the 10 s before it. Returns its row."""
        i = self.index_at(t)
        if i == self.index:
            return i
        self.index = i
        t_row = float(self.cols["time"][i])
        lo = int(np.searchsorted(self.cols["time"], t_row - self.scene.plots.window_s))
        self.scene.plots.clear()
        self.scene.plots.add_columns({k: v[lo:i + 1] for k, v in self.cols.items()}, stride=max(1, (i + 1 - lo) // 1000))
        row = drawing.row_at(self.cols, i)
        if self.scene.bricks:  # a recording keeps no body poses: the bricks where the Duplo scene puts them
            T = drawing.pose(row)
            if T is not None:
                self.scene.set_bodies(duplo_bodies(T))
        self.scene.draw(row, self._info(row), plot_rows={k: v[i:i] for k, v in self.cols.items()})
        return i

    def _info(self, row: dict) -> dict:
        sid, seq = int(row["skill_id"]), int(row["seq"])
        info = {"name": self._names.get(sid, "idle (holding)" if sid == 0 else f"skill {sid}"),
                "state": skill_state_name(int(row["skill_state"]))}
        ended = [s for end, s in self._ends if end <= seq]
        if ended:
            s = max(ended, key=lambda s: s.end_seq)
            info["reason"] = f"{s.name} {skill_state_name(s.state)}: {reason_name(s.reason)}"
        return info

    def run(self, seconds: float | None = None) -> None:
        period = 1.0 / self.rate_hz
        end = None if seconds is None else time.monotonic() + seconds
        t = 0.0
        last = time.monotonic()
        while not self._stop.is_set() and (end is None or time.monotonic() < end):
            now = time.monotonic()
            if self.playing.value:
                t = float(self.timeline.value) + (now - last) * float(self.speed.value)
                if t > self.duration:
                    t = 0.0  # loop
                self._seeking = True
                self.timeline.value = t
                self._seeking = False
                self.seek(t)
            last = now
            time.sleep(max(0.0, period - (time.monotonic() - now)))

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        self.stop()
        self.server.stop()
