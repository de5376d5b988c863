"""What a robot is: its URDF, joints, limits and frames — read once, shared by model, backends and safety.

The Panda comes from example-robot-data's URDF (the same file for the pinocchio model and for the
MuJoCo scene), with the limits of the Franka datasheet (SPEC.md §5) where the URDF has none.
"""

from __future__ import annotations

import importlib.metadata
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vilc.server.errors import ConfigError

#: Franka's "ready" posture: elbow up, end effector pointing down.
PANDA_HOME = (0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4)


def example_robot_data_file(relative: str) -> Path:
    """A file shipped by the example-robot-data wheel, e.g. ``robots/panda_description/urdf/panda.urdf``."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        raise ConfigError("example-robot-data is not installed: pip install example-robot-data") from None
    path = Path(str(dist.locate_file(f"cmeel.prefix/share/example-robot-data/{relative}")))
    if not path.exists():
        raise ConfigError(f"example-robot-data has no {relative} (looked at {path}); reinstall example-robot-data")
    return path


@dataclass(frozen=True)
class RobotDescription:
    """A 7-DoF Franka arm with a parallel gripper."""

    name: str
    urdf: Path
    arm_joints: tuple[str, ...]
    finger_joints: tuple[str, ...]
    ee_frame: str  # the end-effector (TCP) frame of O_T_EE
    flange_frame: str
    home: np.ndarray  # [rad], shape (7,)
    q_min: np.ndarray  # [rad], shape (7,)
    q_max: np.ndarray
    dq_max: np.ndarray  # [rad/s], shape (7,)
    tau_max: np.ndarray  # [Nm], shape (7,)
    dtau_max: float = 1000.0  # [Nm/s] (SPEC §5)
    gripper_max_width: float = 0.08  # [m]
    link_frames: tuple[str, ...] = field(default=())  # frames whose origins virtual walls check

    @property
    def dof(self) -> int:
        """The arm's joints (7)."""
        return len(self.arm_joints)

    @property
    def mesh_dir(self) -> Path:
        """The folder of the robot's meshes."""
        return self.urdf.parent.parent / "meshes"

    def urdf_text_with_stl_meshes(self) -> str:
        """The URDF with its mesh URIs made absolute and each visual .dae replaced by the link's collision
        .stl: what MuJoCo reads (server/backends/scene.py) and what ``vilc view`` draws."""
        text = self.urdf.read_text()
        meshes = str(self.mesh_dir)
        text = re.sub(r"package://[^\"']*?/meshes/visual/([A-Za-z0-9_]+)\.dae", meshes + r"/collision/\1.stl", text)
        return re.sub(r"package://[^\"']*?/meshes/collision/", meshes + "/collision/", text)


def _urdf_limits(urdf: Path, joints: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    root = ET.parse(urdf).getroot()
    by_name = {j.get("name"): j for j in root.iter("joint")}
    lo, hi, vel, eff = [], [], [], []
    for name in joints:
        joint = by_name.get(name)
        limit = None if joint is None else joint.find("limit")
        if limit is None:
            raise ConfigError(f"{urdf}: joint {name!r} has no <limit>; a Franka URDF names every arm joint's limits")
        lower, upper, velocity, effort = (limit.get(a) for a in ("lower", "upper", "velocity", "effort"))
        if lower is None or upper is None or velocity is None or effort is None:
            raise ConfigError(f"{urdf}: joint {name!r}'s <limit> lacks one of lower, upper, velocity, effort")
        lo.append(float(lower))
        hi.append(float(upper))
        vel.append(float(velocity))
        eff.append(float(effort))
    return np.array(lo), np.array(hi), np.array(vel), np.array(eff)


def panda() -> RobotDescription:
    """The Panda's description: limits from example-robot-data's URDF, joints (7,) [rad], [rad/s], [Nm]."""
    urdf = example_robot_data_file("robots/panda_description/urdf/panda.urdf")
    arm = tuple(f"panda_joint{i}" for i in range(1, 8))
    q_min, q_max, dq_max, tau_max = _urdf_limits(urdf, arm)
    return RobotDescription(
        name="panda",
        urdf=urdf,
        arm_joints=arm,
        finger_joints=("panda_finger_joint1", "panda_finger_joint2"),
        ee_frame="panda_hand_tcp",
        flange_frame="panda_link8",
        home=np.array(PANDA_HOME),
        q_min=q_min,
        q_max=q_max,
        dq_max=dq_max,
        tau_max=tau_max,
        link_frames=tuple(f"panda_link{i}" for i in range(2, 9)) + ("panda_hand",),
    )


def fr3() -> RobotDescription:  # the FR3, its URDF from franky-sim (vilc.server.backends.fr3_description)
    """The FR3's description (its URDF from franky-sim)."""
    from vilc.server.backends.fr3_description import fr3 as build  # imported here: it imports this module
    return build()


ROBOTS = {"panda": panda, "fr3": fr3}


def load(robot: str) -> RobotDescription:
    """The description of ``robot`` (``panda``, ``fr3``); ConfigError naming the valid ones."""
    try:
        return ROBOTS[robot]()
    except KeyError:
        raise ConfigError(f"unknown robot {robot!r}; valid: {', '.join(sorted(ROBOTS))}") from None
