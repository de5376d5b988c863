"""What the page shows, drawn with viser: the arm from the server's URDF and meshes, the end-effector
and desired frames, the external force, the stiffness ellipsoid, the Duplo bricks, scrolling plots and
the skill's and the loop's figures. The same :class:`ArmScene` draws a live server and a recording."""

from __future__ import annotations

import html
import tempfile
import time
from pathlib import Path

import numpy as np
import viser
from vilc.protocol import geometry
from vilc.tools.view import drawing
from viser.extras import ViserUrdf

#: the body names of the Duplo scene's bricks (server/backends/duplo.py)
DUPLO_BODIES = ("brick_base", "brick_held")
_ARM_COLOUR = (0.80, 0.80, 0.79)
_X = {"x": {"time": False}}  # the plots' x axis: seconds before now, not a date
_SAFETY_SHOWN = ("torque_clamp", "torque_rate", "joint_position", "joint_velocity", "stiffness_rate", "pose_error",
                 "stream_jump", "stream_lead")


def urdf_with_server_meshes(desc) -> Path:
    """The robot's URDF as the server's simulator reads it (absolute mesh paths, the collision .stl meshes
    MuJoCo draws in place of the visual .dae), so the page shows the arm the simulator simulates. Written
    to a temporary file; returns its path."""
    out = Path(tempfile.mkdtemp(prefix="vilc-view-")) / desc.urdf.name
    out.write_text(desc.urdf_text_with_stl_meshes())
    return out


class ArmScene:
    """The scene and the panel of one robot on a viser server. ``draw(row, ...)`` shows one state (a row
    of state columns); the caller decides how often (≥ 30 Hz live)."""

    #: camera views (position, look-at) [m]: the whole cell, or close to the Duplo bricks
    CAMERAS = {"cell": ((1.25, -0.95, 0.75), (0.35, 0.0, 0.3)), "closeup": ((0.92, -0.48, 0.22), (0.48, 0.0, 0.09))}

    def __init__(self, server: viser.ViserServer, robot: str = "panda", duplo: bool = False,
                 camera: str = "cell") -> None:
        from vilc.server import (
            description,  # the URDF's path and frames only: no simulator, no server code
        )

        self.server = server
        self.desc = description.load(robot)
        scene, gui = server.scene, server.gui
        scene.set_up_direction("+z")
        scene.configure_default_lights(True, cast_shadow=False)  # shadows double a software-rendered frame's cost
        position, look_at = self.CAMERAS[camera]
        server.initial_camera.position, server.initial_camera.look_at = position, look_at
        server.initial_camera.up = (0.0, 0.0, 1.0)
        scene.add_grid("/ground", width=2.0, height=2.0, cell_size=0.1, position=(0.3, 0.0, -0.001))
        scene.add_frame("/arm", show_axes=False)
        self.urdf = ViserUrdf(server, urdf_with_server_meshes(self.desc), root_node_name="/arm",
                              mesh_color_override=_ARM_COLOUR)
        self._joint_names = self.urdf.get_actuated_joint_names()
        self.ee = scene.add_frame("/ee", axes_length=0.09, axes_radius=0.004)
        self.target = scene.add_frame("/target", axes_length=0.12, axes_radius=0.0025, origin_color=(120, 120, 255))
        self.ellipsoid = scene.add_icosphere("/stiffness", radius=1.0, subdivisions=3, color=(60, 170, 90),
                                             opacity=0.35, scale=(0.01, 0.01, 0.01))
        self.arrow = scene.add_arrows("/wrench", points=np.zeros((1, 2, 3), np.float32), colors=(230, 40, 30),
                                      shaft_radius=0.005, head_radius=0.012, head_length=0.025)
        self.bricks: dict[str, viser.FrameHandle] = {}
        if duplo:
            self._add_bricks()
        # the panel
        self.banner = gui.add_html("")
        self.status = gui.add_markdown("connecting…")
        self.plot_force = gui.add_uplot(data=(np.zeros(2), np.zeros(2)), series=(
            {"label": "t [s]"}, {"label": "|f_ext| [N]", "stroke": "#d33"}), title="contact force", aspect=2.2, scales=_X)
        self.plot_k = gui.add_uplot(data=(np.zeros(2),) * 4, series=(
            {"label": "t [s]"}, {"label": "k_x", "stroke": "#d33"}, {"label": "k_y", "stroke": "#3a3"},
            {"label": "k_z", "stroke": "#33d"}), title="translational stiffness [N/m]", aspect=2.2, scales=_X)
        self.plot_err = gui.add_uplot(data=(np.zeros(2), np.zeros(2)), series=(
            {"label": "t [s]"}, {"label": "|p_d − p| [mm]", "stroke": "#a3a"}), title="tracking error", aspect=2.2, scales=_X)
        # the state's UNIX time, last of every frame's updates: a page can tell how old what it draws is
        self.stamp = gui.add_html('<span id="vilc-stamp" data-wall="0" data-seq="0"></span>')
        self.plots = drawing.Plots()
        self.frames = 0
        self._last_plot = 0.0
        self._last_status = 0.0
        self.last_row: dict | None = None

    def _add_bricks(self) -> None:
        from vilc.server.backends.duplo import (  # the scene's own numbers
            BLUE,
            GEOMETRY,
            RED,
        )

        g = GEOMETRY
        for name, rgba in zip(DUPLO_BODIES, (BLUE, RED)):
            frame = self.server.scene.add_frame(f"/bricks/{name}", show_axes=False, visible=False)
            colour = tuple(int(255 * c) for c in rgba[:3])
            self.server.scene.add_box(f"/bricks/{name}/body", dimensions=(2 * g.half_width, 2 * g.half_width, g.height),
                                      color=colour, position=(0.0, 0.0, g.height / 2))
            for i, (x, y) in enumerate([(sx * g.pitch / 2, sy * g.pitch / 2) for sx in (-1, 1) for sy in (-1, 1)]):
                self.server.scene.add_cylinder(f"/bricks/{name}/stud{i}", radius=g.stud_radius, height=g.stud_height,
                                               color=colour, position=(x, y, g.height + g.stud_height / 2))
            self.bricks[name] = frame

    # ------------------------------------------------------------------ drawing
    def set_bodies(self, poses: dict[str, np.ndarray]) -> None:
        """Body poses (4x4, base frame) of the scene's objects."""
        for name, T in poses.items():
            frame = self.bricks.get(name)
            if frame is not None:
                frame.position = T[:3, 3]
                frame.wxyz = geometry.matrix_to_quat(T[:3, :3])
                frame.visible = True

    def draw(self, row: dict, info: dict | None = None, plot_rows: dict[str, np.ndarray] | None = None) -> None:
        """Show state ``row``; ``info``: the skill's name, state and termination reason (strings);
        ``plot_rows``: state columns for the plots since the last call (else the row itself is added)."""
        now = time.monotonic()
        with self.server.atomic():
            q = np.asarray(row["q"], dtype=float)
            cfg = np.zeros(len(self._joint_names))
            cfg[:7] = q
            cfg[7:] = float(row["gripper_width"]) / 2  # each finger opens half the width
            self.urdf.update_cfg(cfg)
            T = drawing.pose(row)
            if T is not None:
                self.ee.position, self.ee.wxyz = T[:3, 3], geometry.matrix_to_quat(T[:3, :3])
                ell = drawing.stiffness_ellipsoid(row["K"])
                self.ellipsoid.position = T[:3, 3]
                self.ellipsoid.wxyz = ell.wxyz
                self.ellipsoid.scale = tuple(float(x) for x in ell.lengths)
            Td = drawing.pose(row, "O_T_EE_d")
            self.target.visible = Td is not None
            if Td is not None:
                self.target.position, self.target.wxyz = Td[:3, 3], geometry.matrix_to_quat(Td[:3, :3])
            self.arrow.points = drawing.wrench_arrow(row)[None].astype(np.float32)
            if plot_rows is not None:
                self.plots.add_columns(plot_rows)
            else:
                self.plots.add(row)
            if now - self._last_plot >= 0.1:  # the plots at 10 Hz: 3 x 1000 points is most of a frame's bytes
                self._last_plot = now
                t, v = self.plots.series()
                self.plot_force.data = (t, v[:, 0])
                self.plot_k.data = (t, v[:, 1], v[:, 2], v[:, 3])
                self.plot_err.data = (t, v[:, 4])
            if now - self._last_status >= 0.2:
                self._last_status = now
                self.status.content = status_markdown(row, info or {})
            self.stamp.content = (f'<span id="vilc-stamp" data-wall="{float(row["wall_time"]):.6f}" '
                                  f'data-seq="{int(row["seq"])}"></span>')
        self.frames += 1
        self.last_row = row


def duplo_bodies(tcp: np.ndarray) -> dict[str, np.ndarray]:
    """The Duplo bricks' poses (4x4) for a TCP pose, as the scene builds them: the base brick fixed on the
    table, the held brick a child of the TCP (its bottom ``held_offset`` along the TCP's z, turned over)."""
    from vilc.server.backends.duplo import GEOMETRY as g

    base = np.eye(4)
    base[:2, 3] = g.base_xy
    held = np.eye(4)
    held[:3, :3] = np.diag([1.0, -1.0, -1.0])  # quat (0, 1, 0, 0): half a turn about x
    held[2, 3] = g.held_offset
    return {"brick_base": base, "brick_held": tcp @ held}


def status_markdown(row: dict, info: dict) -> str:
    """The panel's text: the skill (name, state, termination reason), the tick's figures and the safety
    layer's clip counters."""
    esc = lambda s: html.escape(str(s))  # noqa: E731
    lines = [f"**skill** {esc(info.get('name', '?'))} · {esc(info.get('state', '?'))}"
             + (f" · ended: {esc(info['reason'])}" if info.get("reason") else ""),
             f"**tick** {float(row['compute_ns']) / 1e3:.0f} µs · p99 {esc(info.get('tick_p99', '–'))} µs · "
             f"deadline misses {int(row['deadline_misses'])}",
             f"**time** {float(row['time']):.3f} s · seq {int(row['seq'])}"
             + (f" · page {info['fps']:.0f} frames/s" if info.get("fps") else "")]
    clips = [f"{k.replace('_', ' ')} {int(row['safety.' + k])}" for k in _SAFETY_SHOWN if int(row["safety." + k])]
    lines.append("**safety clips** " + (", ".join(clips) if clips else "none"))
    return "  \n".join(lines)
