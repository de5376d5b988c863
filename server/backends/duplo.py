"""The Duplo assembly of the thesis (SPEC §4), simulated: a 2x2 brick fixed to the table and a
second one held by the hand, whose cavity must be pressed over the first one's studs.

The contact is modelled, not scripted: four studs (cylinders) on the base brick; the held brick's
open bottom has four walls and a central tube that grip the studs with a small interference, so
seating takes a push against friction, a small lateral offset is guided in by the compliant
contact, and a large one lands the walls on the stud tops and jams. Dimensions follow a Duplo 2x2
brick (16 mm stud pitch, 9.4 mm studs, 19.2 mm body); the walls are thickened so that the studs
touch them, as the real brick's do.

``DuploGeometry`` holds the numbers the tools need too (the seated pose, the success test); the
server exposes them through ``body_pose`` and the scene's info.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from vilc.server.backends.scene import ARM_CONAFFINITY, ARM_CONTYPE, WORLD_CONAFFINITY, WORLD_CONTYPE


@dataclass(frozen=True)
class DuploGeometry:
    half_width: float = 0.0159  # [m] half of the 31.8 mm footprint
    height: float = 0.0192  # [m] body height, studs excluded
    stud_radius: float = 0.0047
    stud_height: float = 0.0045
    pitch: float = 0.016  # stud spacing
    interference: float = 3.0e-5  # [m] how much wider the studs are than their sockets (the press fit)
    lead_in: float = 0.0012  # [m] height of the chamfer at the top of each stud (the lead-in that centres the brick)
    chamfer: float = 0.0010  # [m] how much narrower the stud's top face is than its side
    top_plate: float = 0.002  # [m] thickness of the held brick's top
    base_xy: tuple[float, float] = (0.5, 0.0)  # base brick centre on the table [m]
    held_offset: float = 0.012  # [m] held brick's bottom below the TCP, along the EE z axis
    friction: float = 0.45  # ABS on ABS

    @property
    def base_top(self) -> float:
        """Height of the base plate's top above its bottom [m]."""
        return self.height

    @property
    def grip_width(self) -> float:
        """Gripper opening that holds the brick [m]."""
        return 2 * self.half_width + 0.001

    @property
    def seated_tcp(self) -> np.ndarray:
        """TCP position [m] with the held brick fully seated (its bottom on the base's top)."""
        return np.array([*self.base_xy, self.base_top + self.held_offset])


GEOMETRY = DuploGeometry()
RED = (0.85, 0.12, 0.10, 1.0)
BLUE = (0.10, 0.35, 0.85, 1.0)
# stiff, well-damped contacts where bricks rest on each other (timeconst >= 2 physics steps of 0.5 ms)
SOLREF = (0.002, 1.0)
SOLIMP = (0.95, 0.99, 0.0005, 0.5, 2.0)
# the studs' press fit is softer: it decides the seating force (friction of the studs in their sockets);
# with these numbers a slow push needs about 12 N to start the insertion and 16 N to seat the brick
# (measured), so the thesis's 800 N/m against a goal 3 cm below (24 N) presses it home with margin
STUD_SOLREF = (0.06, 1.0)
# The contact's cost, cut where the physics allows (measured by tests/unit/test_duplo_contact.py: the
# press fit's force along a slow push is the same within 1 %, the tick in the fit ~3x cheaper):
# condim 3 (the fit's torsional friction changes no force), the CG solver (1-2 iterations here, as
# Newton's, each cheaper on 60 rows), and one 1 ms physics step per tick (the fit's time constant is 60 ms,
# the resting contacts' 2 ms is 2 steps).
CONDIM = 3
TIMESTEP = 0.001


def _geom(body: mujoco.MjsBody, name: str, gtype: mujoco.mjtGeom, size: Sequence[float], pos: Sequence[float],
          rgba: Sequence[float], world: bool, g: DuploGeometry, margin: float = 0.0,
          solref: Sequence[float] = SOLREF, priority: int = 0) -> mujoco.MjsGeom:
    contype, conaffinity = (WORLD_CONTYPE, WORLD_CONAFFINITY) if world else (ARM_CONTYPE, ARM_CONAFFINITY)
    return body.add_geom(name=name, type=gtype, size=size, pos=pos, rgba=rgba, contype=contype,
                         conaffinity=conaffinity, condim=CONDIM, friction=[g.friction, 0.005, 0.0001],
                         solref=list(solref), solimp=list(SOLIMP), margin=margin, priority=priority)


def _stud_mesh(spec: mujoco.MjSpec, g: DuploGeometry, name: str = "duplo_stud", segments: int = 32) -> str:
    """A stud as one convex mesh: a cylinder slightly wider than its socket with a conical chamfer on
    top, origin at its base centre. One convex shape, so there is no inner ledge a wall could catch."""
    r = g.stud_radius + g.interference
    a = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    rings = [(r, 0.0), (r, g.stud_height - g.lead_in), (r - g.chamfer, g.stud_height)]
    verts = [[rad * np.cos(t), rad * np.sin(t), z] for rad, z in rings for t in a]
    spec.add_mesh(name=name, uservert=np.asarray(verts).ravel().tolist())
    return name


def _studs(g: DuploGeometry) -> list[tuple[float, float]]:
    h = g.pitch / 2
    return [(sx * h, sy * h) for sx in (-1, 1) for sy in (-1, 1)]


def add_duplo(spec: mujoco.MjSpec, g: DuploGeometry = GEOMETRY) -> DuploGeometry:
    """Add the base brick to the table and the held brick to the hand; returns the geometry."""
    box, cyl = mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CYLINDER
    spec.option.timestep = max(spec.option.timestep, TIMESTEP)  # a finer configured step is coarsened
    spec.option.solver = mujoco.mjtSolver.mjSOL_CG
    # --- base brick, fixed to the table (its bottom on the table top at z = 0)
    base = spec.worldbody.add_body(name="brick_base", pos=[*g.base_xy, 0.0])
    _geom(base, "brick_base_body", box, [g.half_width, g.half_width, g.height / 2], [0, 0, g.height / 2], BLUE, True, g)
    # Each stud is slightly wider than its socket (the press fit) with a chamfered top: a wall coming
    # down meets the chamfer's slope, not a ledge, and is pushed sideways into the fit (a slightly
    # misaligned brick is centred); a brick off by more than the chamfer lands on the studs and jams.
    mesh = _stud_mesh(spec, g)
    for i, (x, y) in enumerate(_studs(g)):
        stud = _geom(base, f"brick_base_stud{i}", mujoco.mjtGeom.mjGEOM_MESH, [0, 0, 0], [x, y, g.height], BLUE, True, g,
                     solref=STUD_SOLREF, priority=1)
        stud.meshname = mesh
    # the seat: where the held brick's frame (its bottom centre) is when it is fully home
    base.add_body(name="brick_seat", pos=[0.0, 0.0, g.base_top])
    # --- held brick: a child of the TCP frame, its bottom held_offset below the TCP, z up
    tcp = spec.body("panda_hand_tcp")
    held = tcp.add_body(name="brick_held", pos=[0.0, 0.0, g.held_offset], quat=[0.0, 1.0, 0.0, 0.0])
    held.mass = 0.008
    held.inertia = [1e-6, 1e-6, 1e-6]
    held.explicitinertial = True
    cavity = g.height - g.top_plate
    socket = g.pitch / 2 + g.stud_radius  # inner face of the walls, from the centre
    wall = g.half_width - socket
    _geom(held, "brick_held_top", box, [g.half_width, g.half_width, g.top_plate / 2],
          [0, 0, cavity + g.top_plate / 2], RED, False, g)
    for i, (axis, sign) in enumerate([(0, 1), (0, -1), (1, 1), (1, -1)]):
        pos = [0.0, 0.0, cavity / 2]
        pos[axis] = sign * (socket + wall / 2)
        size = [g.half_width, g.half_width, cavity / 2]
        size[axis] = wall / 2
        _geom(held, f"brick_held_wall{i}", box, size, pos, RED, False, g)
    tube = g.pitch / np.sqrt(2) - g.stud_radius  # touches all four studs
    _geom(held, "brick_held_tube", cyl, [tube, cavity / 2], [0, 0, cavity / 2], RED, False, g)
    for i, (x, y) in enumerate(_studs(g)):  # its own studs, for the picture only
        held.add_geom(name=f"brick_held_stud{i}", type=cyl, size=[g.stud_radius, g.stud_height / 2],
                      pos=[x, y, g.height + g.stud_height / 2], rgba=RED, contype=0, conaffinity=0, group=2)
    return g


def insertion_error(tcp_position: np.ndarray, g: DuploGeometry = GEOMETRY) -> tuple[float, float]:
    """(depth missing [m], lateral error [m]) of the held brick for a TCP position."""
    p = np.asarray(tcp_position, dtype=float)
    seated = g.seated_tcp
    return float(p[2] - seated[2]), float(np.linalg.norm(p[:2] - seated[:2]))
