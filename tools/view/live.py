"""``vilc view --connect ENDPOINT``: the page of a running server, drawn at ``rate_hz`` from the state
stream, and with ``--control`` the operator's controls (lease, gizmo, stiffness sliders, buttons).

The viewer is an ordinary client that only reads: it subscribes to the state (every tick arrives; the
page is drawn from the newest, and the plots and the tick's p99 from all of them), the status (skill
names and ends, lease changes), and asks for the Duplo bricks' poses at 10 Hz (``sim/body_pose``, a
read). Without ``--control`` it never sends a command and so never takes the commander lease.
"""

from __future__ import annotations

import html
import json
import logging
import threading
import time
from collections import deque

import numpy as np
import viser
from vilc.client import Arm, Sim, VirtualWalls
from vilc.client.errors import VilcError
from vilc.protocol import codec, geometry
from vilc.tools.view import drawing
from vilc.tools.view.scene import DUPLO_BODIES, ArmScene

log = logging.getLogger("vilc.view")

#: states kept between two frames at most (a lockstep server may run at several kHz)
MAX_PENDING_STATES = 20_000
#: the operator's target moves towards the gizmo at most this fast [m/s], [rad/s]
TARGET_SPEED = (0.25, 1.0)
#: the operator's workspace [m] (base frame): the target is clipped into it and a virtual wall guards it
WALLS = ((0.15, -0.6, 0.005), (0.85, 0.6, 0.9))


class StateTap:
    """Keeps every state the server publishes until the page's next frame takes them (a byte copy per
    state on Zenoh's thread; the decoding happens on the drawing thread, all states of a frame at once)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._pending: deque[bytes] = deque(maxlen=MAX_PENDING_STATES)
        self.received = 0

    def __call__(self, payload: bytes) -> None:
        if len(payload) != codec.LAYOUT.size:
            return  # not the server's fixed layout (a stranger's bytes): the page shows only the server's
        with self._lock:
            self._pending.append(payload)
            self.received += 1

    def take(self) -> dict[str, np.ndarray] | None:
        """State columns of every state since the last call, oldest first; None when none came."""
        with self._lock:
            if not self._pending:
                return None
            data, self._pending = b"".join(self._pending), deque(maxlen=MAX_PENDING_STATES)
        records = np.frombuffer(data, dtype=np.uint8).reshape(-1, codec.LAYOUT.size)
        records = records[codec.LAYOUT.matches(records)]
        return codec.state_columns(records) if records.shape[0] else None


def decimate(cols: dict[str, np.ndarray], dt: float, last_t: float) -> tuple[dict[str, np.ndarray], float]:
    """The rows of ``cols`` at least ``dt`` [s] of robot time apart, after ``last_t``; and the new last time."""
    keep = []
    for i, t in enumerate(cols["time"]):
        if t - last_t >= dt or t < last_t:  # t < last_t: a reset or a new server restarted the clock
            keep.append(i)
            last_t = float(t)
    idx = np.asarray(keep, dtype=int)
    return {k: v[idx] for k, v in cols.items()}, last_t


class LiveView:
    """The page of one live robot. ``run()`` draws until ``stop()``; ``url`` is where it is served."""

    def __init__(self, connect: str, robot: str = "panda", host: str = "127.0.0.1", port: int = 8080, *,
                 control: bool = False, tls=None, insecure: bool = False, rate_hz: float = 30.0,
                 camera: str = "cell") -> None:
        self.arm = Arm(robot, connect, tls=tls, insecure=insecure, timeout=10.0)
        self.rate_hz = rate_hz
        config = json.loads(self.arm.info.config_json or "{}")
        self.duplo = self.arm.info.backend == "mujoco" and config.get("mujoco", {}).get("scene") == "duplo"
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.url = f"http://{host}:{self.server.get_port()}"
        self.scene = ArmScene(self.server, robot, self.duplo, camera)
        self.tap = StateTap()
        self.arm.transport.subscribe(self.arm.keys.state, self.tap)
        self._sim = Sim(robot, connect, tls=tls, insecure=insecure) if self.duplo else None
        self._stop = threading.Event()
        self._compute = deque(maxlen=5000)  # the last 5 s of tick compute [µs], for the panel's p99
        self.fps = 0.0
        self._skill_shown = 0  # the skill the page shows running, and the last one that ended
        self._ended = 0
        self.operator = Operator(self) if control else None

    # ------------------------------------------------------------------ the panel's skill line
    def skill_info(self, row: dict) -> dict:
        """The panel's skill line: the running skill's name and state, and how the last one ended."""
        sid = int(row["skill_id"])
        if sid != self._skill_shown:  # the previous skill ended: its status tells how
            if self._skill_shown:
                self._ended = self._skill_shown
            self._skill_shown = sid
        result = self.arm.skill_result(sid) if sid else None
        info = {"name": result.name if result else ("idle (holding)" if sid == 0 else f"skill {sid}"),
                "state": drawing_state(row)}
        ended = self.arm.skill_result(self._ended) if self._ended else None
        if ended is not None and ended.finished:
            info["reason"] = f"{ended.name} {ended.state}: {ended.reason}" + (f" ({ended.detail})" if ended.detail else "")
        if self._compute:
            info["tick_p99"] = f"{np.percentile(np.fromiter(self._compute, float), 99):.0f}"
        info["fps"] = self.fps
        return info

    # ------------------------------------------------------------------ loops
    def _bodies(self) -> None:
        """The bricks' poses at 10 Hz (they move only when the arm moves them)."""
        failures = 0
        while not self._stop.wait(0.1):
            try:
                poses = {name: self._sim.body_pose(name, timeout=2.0) for name in DUPLO_BODIES}
            except VilcError as exc:  # a busy server answers late: the bricks stay where they were drawn
                failures += 1
                if failures in (1, 10, 100, 1000):
                    log.warning("body poses (%d failed so far): %s", failures, exc)
                continue
            self.scene.set_bodies(poses)

    def run(self, seconds: float | None = None) -> None:
        """Draw at ``rate_hz`` (for ``seconds``, else until :meth:`stop`)."""
        if self._sim is not None:
            threading.Thread(target=self._bodies, name="vilc-view-bodies", daemon=True).start()
        period = 1.0 / self.rate_hz
        end = None if seconds is None else time.monotonic() + seconds
        last_plot_t = -np.inf
        frames, t_fps = 0, time.monotonic()
        nxt = time.monotonic()
        while not self._stop.is_set() and (end is None or time.monotonic() < end):
            cols = self.tap.take()
            if cols is not None:
                self._compute.extend((cols["compute_ns"] / 1e3).tolist())
                plot_rows, last_plot_t = decimate(cols, 0.01, last_plot_t)  # 100 Hz of robot time for the plots
                row = drawing.row_at(cols, -1)
                if self.operator is not None:
                    self.operator.tick(row)
                self.scene.draw(row, self.skill_info(row), plot_rows)
                frames += 1
            now = time.monotonic()
            if now - t_fps >= 1.0:
                self.fps, frames, t_fps = frames / (now - t_fps), 0, now
            nxt += period
            if nxt < now:  # fell behind (a slow machine): draw the next frame now, no burst to catch up
                nxt = now
            time.sleep(max(0.0, nxt - now))

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        self.stop()
        if self.operator is not None:
            self.operator.release("the viewer closed")
        if self._sim is not None:
            self._sim.close()
        self.arm.close()
        self.server.stop()


def drawing_state(row: dict) -> str:
    from vilc.client.state import skill_state_name

    return skill_state_name(int(row["skill_state"]))


class Operator:
    """``--control``: the page holds the commander lease while a browser shows it. A gizmo on the target
    streams impedance targets (towards the gizmo at most :data:`TARGET_SPEED`, clipped into
    :data:`WALLS`, with a virtual wall as the stream's termination), sliders stream the stiffness (the
    server's Theorem 1 guard limits how fast it rises, as for any stream), buttons run guide mode, hold,
    stop and home. When the last page closes the lease is given back: the server ends the skill and the
    arm holds."""

    def __init__(self, view: LiveView) -> None:
        self.view = view
        self.arm = view.arm
        server = view.server
        self._lock = threading.Lock()
        self.stream = None
        self.target: np.ndarray | None = None  # the last target sent (4x4)
        self._want = False  # the operator touched the gizmo or a slider: stream
        self.holding = False  # a page is open and the lease was granted: the page may command
        self._granted = False  # the lease was granted and not given back yet
        self._last_send = 0.0
        lockstep = self.arm.info.clock == "lockstep"
        # lockstep runs faster than the wall clock: a stream timeout counts simulated time
        self.timeout_s = 5.0 if lockstep else 0.5
        gui = server.gui
        with gui.add_folder("operator", order=view.scene.status.order + 0.5):  # above the plots
            self.k_t = gui.add_slider("translational stiffness [N/m]", min=0.0, max=3000.0, step=50.0, initial_value=800.0)
            self.k_r = gui.add_slider("rotational stiffness [Nm/rad]", min=0.0, max=150.0, step=5.0, initial_value=30.0)
            self.b_guide = gui.add_button("guide mode")
            self.b_hold = gui.add_button("hold")
            self.b_stop = gui.add_button("stop", color="red")
            self.b_home = gui.add_button("home")
            self.b_take = gui.add_button("take control")
            self.message = gui.add_markdown("")
        self.gizmo = server.scene.add_transform_controls("/gizmo", scale=0.18, depth_test=False)
        self.gizmo.on_update(lambda _e: self._touched())
        self.k_t.on_update(lambda _e: self._touched())
        self.k_r.on_update(lambda _e: self._touched())
        self.b_guide.on_click(lambda _e: self._run(lambda: self.arm.run_guide_mode(3600.0, block=False)))
        self.b_hold.on_click(lambda _e: self._run(lambda: self.arm.hold()))
        self.b_stop.on_click(lambda _e: self._run(lambda: self.arm.stop_skill()))
        self.b_home.on_click(lambda _e: self._run(lambda: self.arm.goto_joints(self.view.scene.desc.home, duration=4.0,
                                                                                block=False)))
        self.b_take.on_click(lambda _e: self.acquire(force=True))
        self._pages: set[int] = set()  # the browsers showing the page now
        server.on_client_connect(self._page_opened)
        server.on_client_disconnect(self._page_closed)
        self._banner(False, "no page open yet")

    # ------------------------------------------------------------------ the lease
    def _page_opened(self, client: viser.ClientHandle) -> None:
        self._pages.add(client.client_id)
        log.info("page %d opened (%d open)", client.client_id, len(self._pages))
        self.acquire()

    def _page_closed(self, client: viser.ClientHandle) -> None:
        self._pages.discard(client.client_id)
        log.info("page %d closed (%d open)", client.client_id, len(self._pages))
        if not self._pages:  # the last page went (closed, reloaded, or its connection lost)
            self.release("the page was closed")

    def _banner(self, holding: bool, why: str = "") -> None:
        if holding:
            text, style = (f"<b>IN CONTROL</b> of robot '{html.escape(self.arm.robot)}': this page holds the commander "
                           "lease; closing it releases the lease and the arm holds."), "background:#c62828;color:#fff"
        else:
            text, style = f"<b>not in control</b> ({html.escape(why)})", "background:#eee;color:#333"
        self.view.scene.banner.content = (f'<div id="vilc-banner" data-control="{int(holding)}" style="{style};'
                                          f'padding:6px 8px;border-radius:4px;font-size:0.85em">{text}</div>')

    def acquire(self, force: bool = False) -> bool:
        try:
            self.arm.take_control(force=force)
        except VilcError as exc:
            self._banner(False, str(exc))
            return False
        with self._lock:
            self.holding = self._granted = True
        self._banner(True)
        return True

    def release(self, why: str) -> None:
        with self._lock:
            self.holding = self._want = False  # no command after this (the first one would take the lease again)
            self._end_stream()
        if not self._granted:
            return
        self._granted = False
        try:
            self.arm.release_control()
            log.info("released the lease: %s", why)
        except Exception as exc:  # not held (taken over), or the connection is gone: nothing to give back
            log.info("releasing the lease (%s): %s", why, exc)
        self._banner(False, why)

    # ------------------------------------------------------------------ commands
    def _say(self, text: str) -> None:
        self.message.content = text

    def _run(self, fn) -> None:
        """A button: end the gizmo's stream, run ``fn``; a refusal is shown, not raised."""
        with self._lock:
            self._want = False
            self._end_stream()
            if not self.holding:
                self._say("not in control: no page holds the lease")
                return
        try:
            fn()
            self._say("")
        except VilcError as exc:
            self._say(f"refused: {exc}")
        self._snap_gizmo()

    def _end_stream(self) -> None:
        if self.stream is not None:
            self.stream.closed = True  # the next skill replaces it; no stop request racing that skill
            self.stream = None
        self.target = None

    def _snap_gizmo(self) -> None:
        T = self.arm.get_pose()
        self.gizmo.position, self.gizmo.wxyz = T[:3, 3], geometry.matrix_to_quat(T[:3, :3])

    def _touched(self) -> None:
        self._want = True

    def _stiffness(self) -> list[float]:
        return [float(self.k_t.value)] * 3 + [float(self.k_r.value)] * 3

    def tick(self, row: dict) -> None:
        """Once per frame (the drawing thread): keep the gizmo's stream fed at the frame rate."""
        with self._lock:
            if self.stream is not None and self.arm.is_skill_done(self.stream.skill_id):
                res = self.arm.skill_result(self.stream.skill_id)
                self._say(f"the stream ended: {res.state}, {res.reason} {res.detail}")
                self.stream, self.target, self._want = None, None, False
                self._snap_gizmo()
            if not self.holding:
                return
            if self.stream is None and not self._want:
                if self.target is None and int(row["skill_id"]) == 0:
                    self._snap_gizmo_to(row)
                return
            try:
                if self.stream is None:
                    self.stream = self.arm.start_impedance_stream(stiffness=self._stiffness(), timeout_s=self.timeout_s,
                                                                  walls=VirtualWalls(*WALLS), name="operator")
                    self.target = drawing.pose(row)
                self._send(row)
            except VilcError as exc:
                self._say(f"refused: {exc}")
                self._end_stream()
                self._want = False

    def _snap_gizmo_to(self, row: dict) -> None:
        T = drawing.pose(row)
        if T is not None:
            self.gizmo.position, self.gizmo.wxyz = T[:3, 3], geometry.matrix_to_quat(T[:3, :3])

    def _send(self, row: dict) -> None:
        now = time.monotonic()
        dt = min(0.1, now - self._last_send) if self._last_send else 1.0 / self.view.rate_hz
        self._last_send = now
        goal = geometry.pose_matrix(np.asarray(self.gizmo.position, float), np.asarray(self.gizmo.wxyz, float))
        self.target = step_towards(self.target, goal, TARGET_SPEED[0] * dt, TARGET_SPEED[1] * dt)
        self.stream.send(self.target, stiffness=self._stiffness())


def step_towards(T: np.ndarray, goal: np.ndarray, max_dp: float, max_dr: float) -> np.ndarray:
    """``T`` moved towards ``goal`` by at most ``max_dp`` [m] and ``max_dr`` [rad], the position clipped
    into :data:`WALLS` (4x4 poses)."""
    lo, hi = np.asarray(WALLS[0]), np.asarray(WALLS[1])
    p, g = T[:3, 3], np.clip(goal[:3, 3], lo, hi)
    d = g - p
    n = float(np.linalg.norm(d))
    out = np.eye(4)
    out[:3, 3] = p + (d if n <= max_dp else d * (max_dp / n))
    q0, q1 = geometry.matrix_to_quat(T[:3, :3]), geometry.matrix_to_quat(goal[:3, :3])
    if float(np.dot(q0, q1)) < 0:
        q1 = -q1
    angle = 2 * np.arccos(min(1.0, abs(float(np.dot(q0, q1)))))
    s = 1.0 if angle <= max_dr else max_dr / angle
    out[:3, :3] = geometry.quat_to_matrix(_slerp(q0, q1, s, angle / 2))
    return out


def _slerp(q0: np.ndarray, q1: np.ndarray, s: float, half_angle: float) -> np.ndarray:
    """The unit quaternion a fraction ``s`` of the way from ``q0`` to ``q1`` (same hemisphere; half their angle)."""
    if half_angle < 1e-9:
        return q1
    q = (np.sin((1 - s) * half_angle) * q0 + np.sin(s * half_angle) * q1) / np.sin(half_angle)
    return q / np.linalg.norm(q)
