"""The simulated cell, built with MuJoCo's MjSpec: the arm from example-robot-data's URDF (STL
collision meshes, which MuJoCo reads, also stand in for the .dae visuals), torque actuators, a
coupled gripper, a table, lights and cameras. Scenes with objects (the Duplo bricks) add to it.

Everything is built in code from the same URDF the pinocchio model reads, so the model and the
simulator cannot drift apart; :func:`apply_inertia_mismatch` perturbs the simulator on purpose.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt

from vilc.protocol import geometry
from vilc.server.description import RobotDescription

# Colours of the visual copies of the collision meshes.
_WHITE = (0.93, 0.93, 0.92, 1.0)
_DARK = (0.22, 0.22, 0.24, 1.0)

# Collision filter bits: arm geoms (2) touch the world and objects (1), never each other.
ARM_CONTYPE, ARM_CONAFFINITY = 2, 1
WORLD_CONTYPE, WORLD_CONAFFINITY = 1, 3


@dataclass(frozen=True)
class SceneNames:
    """Names the backend looks up in the compiled model."""

    ee_body: str
    hand_body: str
    finger_joints: tuple[str, ...]
    gripper_actuator: str = "gripper"


def robot_spec(desc: RobotDescription) -> mujoco.MjSpec:
    """The arm alone: URDF → MjSpec with absolute STL mesh paths."""
    text = desc.urdf_text_with_stl_meshes()  # package:// URIs → absolute paths; visual .dae → collision .stl
    text = re.sub(
        r"<robot([^>]*)>",
        r'<robot\1><mujoco><compiler discardvisual="false" fusestatic="false" strippath="false"/></mujoco>',
        text,
        count=1,
    )
    return mujoco.MjSpec.from_string(text)


def _add_cell(spec: mujoco.MjSpec) -> None:
    """Floor, table (top surface at z = 0, the robot's base on it), lights and cameras."""
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.55, 0.55, 0.55]
    spec.visual.headlight.specular = [0.1, 0.1, 0.1]
    spec.visual.global_.offwidth = 1600
    spec.visual.global_.offheight = 1200
    spec.visual.quality.shadowsize = 4096
    spec.visual.map.znear = 0.01

    grid = spec.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                            rgb1=[0.25, 0.28, 0.32], rgb2=[0.32, 0.35, 0.40], width=512, height=512)
    spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
                     rgb1=[0.78, 0.84, 0.92], rgb2=[0.35, 0.40, 0.50], width=256, height=256)
    floor_mat = spec.add_material(name="floor", texrepeat=[6, 6], reflectance=0.05)
    floor_mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = grid.name
    spec.add_material(name="table", rgba=[0.62, 0.52, 0.40, 1.0], specular=0.2)
    spec.add_material(name="metal", rgba=[0.35, 0.35, 0.38, 1.0], specular=0.5)

    wb = spec.worldbody
    wb.add_light(name="sun", pos=[0.6, -0.8, 2.2], dir=[-0.25, 0.35, -1.0], castshadow=True, diffuse=[0.55, 0.55, 0.55],
                 type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    wb.add_light(name="fill", pos=[-1.0, 1.0, 1.5], dir=[0.5, -0.5, -0.6], castshadow=False, diffuse=[0.25, 0.25, 0.25],
                 type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    wb.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[4, 4, 0.1], pos=[0, 0, -0.76], material="floor",
                contype=WORLD_CONTYPE, conaffinity=WORLD_CONAFFINITY)
    table = wb.add_body(name="table", pos=[0.35, 0, 0])
    table.add_geom(name="table_top", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.55, 0.75, 0.02], pos=[0, 0, -0.02],
                   material="table", friction=[0.8, 0.01, 0.001], contype=WORLD_CONTYPE, conaffinity=WORLD_CONAFFINITY)
    for i, (x, y) in enumerate([(0.5, 0.7), (0.5, -0.7), (-0.5, 0.7), (-0.5, -0.7)]):
        table.add_geom(name=f"table_leg{i + 1}", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.03, 0.03, 0.36],
                       pos=[x, y, -0.4], material="metal", contype=WORLD_CONTYPE, conaffinity=WORLD_CONAFFINITY)
    _camera(wb, "front", eye=(1.55, -0.85, 0.75), target=(0.35, 0.0, 0.25), fovy=45)
    _camera(wb, "side", eye=(0.45, -1.55, 0.55), target=(0.45, 0.0, 0.25), fovy=45)
    _camera(wb, "closeup", eye=(0.85, -0.35, 0.25), target=(0.5, 0.0, 0.05), fovy=40)
    _camera(wb, "duplo", eye=(0.64, -0.17, 0.12), target=(0.5, 0.0, 0.035), fovy=40)


def _camera(body: mujoco.MjsBody, name: str, eye: npt.ArrayLike, target: npt.ArrayLike, fovy: float) -> None:
    """A camera at ``eye`` looking at ``target`` with the world's z up."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    fwd = target - eye
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    # camera frame: x right, y up, looking along -z
    R = np.column_stack([right, up, -fwd])
    body.add_camera(name=name, pos=eye.tolist(), fovy=fovy, quat=geometry.matrix_to_quat(R).tolist())


def _style_robot(spec: mujoco.MjSpec, desc: RobotDescription) -> None:
    for g in spec.geoms:
        body = g.parent.name if g.parent is not None else ""
        if not body.startswith("panda"):
            continue
        if g.contype == 0 and g.conaffinity == 0:  # visual copy
            dark = body in ("panda_link0", "panda_hand", "panda_leftfinger", "panda_rightfinger") or body.endswith("link7")
            g.rgba = list(_DARK if dark else _WHITE)
            g.group = 2
        else:
            g.group = 3
            # The arm collides with the world (table, objects), never with itself: self-collision is
            # the robot's own business (its reflexes), not part of these experiments.
            g.contype, g.conaffinity = ARM_CONTYPE, ARM_CONAFFINITY


def build(desc: RobotDescription, timestep: float, gripper_width: float = 0.08) -> tuple[mujoco.MjSpec, SceneNames]:
    """The cell with the arm. Returns the spec (objects may still be added) and the names to look up."""
    spec = robot_spec(desc)
    spec.modelname = "vilc_cell"
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10
    _add_cell(spec)
    _style_robot(spec, desc)
    # Gravity compensation on the arm's bodies, as the Panda does it internally: commanded torques
    # exclude gravity (SPEC §2). Held objects are not compensated (set a load on a real arm).
    for b in spec.bodies:
        if b.name.startswith(("panda_link", "panda_hand", "panda_leftfinger", "panda_rightfinger")):
            b.gravcomp = 1.0
    for name, tau_max in zip(desc.arm_joints, desc.tau_max):
        act = spec.add_actuator(name=f"tau_{name}", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.gainprm[0] = 1.0
        act.forcelimited = True
        act.forcerange = [-tau_max, tau_max]
        act.ctrllimited = True
        act.ctrlrange = [-tau_max, tau_max]
    # Gripper: the URDF's <mimic> makes the second finger mirror the first (MuJoCo turns it into a
    # joint equality); one position servo drives both with the Franka Hand's force limit.
    f1 = desc.finger_joints[0]
    grip = spec.add_actuator(name="gripper", target=f1, trntype=mujoco.mjtTrn.mjTRN_JOINT)
    grip.gaintype = mujoco.mjtGain.mjGAIN_FIXED
    grip.biastype = mujoco.mjtBias.mjBIAS_AFFINE
    grip.gainprm[0] = 2000.0
    grip.biasprm[:3] = [0.0, -2000.0, -40.0]
    grip.ctrllimited = True
    grip.ctrlrange = [0.0, desc.gripper_max_width / 2]
    grip.forcelimited = True
    grip.forcerange = [-70.0, 70.0]
    names = SceneNames(ee_body=desc.ee_frame, hand_body="panda_hand", finger_joints=desc.finger_joints)
    return spec, names


def apply_inertia_mismatch(spec: mujoco.MjSpec, relative_std: float, rng: np.random.Generator) -> dict[str, float]:
    """Scale each arm link's mass and inertia by (1 + relative_std * N(0, 1)), clipped to [0.5, 1.5].

    The pinocchio model keeps the URDF's values, so controller and estimator see a model error.
    Returns the factor applied per body.
    """
    factors: dict[str, float] = {}
    if relative_std <= 0:
        return factors
    for b in spec.bodies:
        if not b.name.startswith("panda_link") or b.mass <= 0:
            continue
        f = float(np.clip(1.0 + relative_std * rng.standard_normal(), 0.5, 1.5))
        b.mass = b.mass * f
        b.inertia = [v * f for v in b.inertia]
        if any(abs(v) > 0 for v in b.fullinertia):
            b.fullinertia = [v * f for v in b.fullinertia]
        factors[b.name] = f
    return factors
