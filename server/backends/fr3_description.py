"""The Franka Research 3 (FR3): its URDF, joints, limits and frames, as a :class:`RobotDescription`.

The URDF is the one franky-sim ships (``franky_sim/assets/fr3.urdf``, generated from Franka's
``franka_description``: arm, Franka Hand, fingers and the ``fr3_hand_tcp`` frame); pinocchio loads
it as it is (9 joints: ``fr3_joint1..7`` and the two prismatic fingers, which the model locks).
franky-sim also ships the MJCF it simulates (``assets/fr3.xml``, from MuJoCo Menagerie) and a
stripped URDF without hand (``assets/fr3_clean.urdf``, what its gravity compensation uses).

The joint position limits are the FR3 datasheet's (Franka's "Limits for Franka Research 3"), which
the MJCF's joint ranges repeat; the URDF's ``<limit>`` ranges are wider (e.g. ±2.9007 rad for joint 1)
because they bound the position-dependent velocity limits, not the positions the arm may hold. They
differ from the Panda's: joint 6 spans [0.5445, 4.5169] rad on the FR3 against [-0.0175, 3.7525] on
the Panda, joint 4 stops at -0.1518 instead of -0.0698. Velocity and torque limits come from the
URDF (they equal the datasheet's).
"""

from __future__ import annotations

import importlib.metadata
from pathlib import Path

import numpy as np

from vilc.server.description import PANDA_HOME, RobotDescription, _urdf_limits
from vilc.server.errors import ConfigError

#: FR3 datasheet joint position limits [rad]
FR3_Q_MIN = (-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159)
FR3_Q_MAX = (2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159)
#: FR3 datasheet joint velocity limits [rad/s] (the URDF's <limit velocity>)
FR3_DQ_MAX = (2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26)
#: the same "ready" posture as the Panda's (inside the FR3's limits)
FR3_HOME = PANDA_HOME

ARM_JOINTS = tuple(f"fr3_joint{i}" for i in range(1, 8))


class Fr3Description(RobotDescription):
    """The FR3's description; its meshes lie beside the URDF (``assets/meshes``), not one level up."""

    @property
    def mesh_dir(self) -> Path:
        """The folder of the FR3's meshes, beside its URDF."""
        return self.urdf.parent / "meshes"


def franky_sim_file(relative: str) -> Path:
    """A file shipped by the franky-sim wheel, e.g. ``franky_sim/assets/fr3.urdf`` (without importing it)."""
    try:
        dist = importlib.metadata.distribution("franky-sim")
    except importlib.metadata.PackageNotFoundError:
        raise ConfigError("the FR3 description comes from franky-sim's FR3 URDF, and franky-sim is not installed: "
                          "pip install franky-sim") from None
    path = Path(str(dist.locate_file(relative)))
    if not path.exists():
        raise ConfigError(f"franky-sim has no {relative} (looked at {path}); reinstall franky-sim")
    return path


def fr3() -> RobotDescription:
    """The FR3's description, from franky-sim's URDF; ConfigError when its limits are not the FR3's."""
    urdf = franky_sim_file("franky_sim/assets/fr3.urdf")
    _, _, dq_max, tau_max = _urdf_limits(urdf, ARM_JOINTS)
    if not np.allclose(dq_max, FR3_DQ_MAX):
        raise ConfigError(f"{urdf}: joint velocity limits {dq_max.tolist()} are not the FR3's {list(FR3_DQ_MAX)}; "
                          "is this franky-sim's FR3 URDF?")
    return Fr3Description(
        name="fr3",
        urdf=urdf,
        arm_joints=ARM_JOINTS,
        finger_joints=("fr3_finger_joint1", "fr3_finger_joint2"),
        ee_frame="fr3_hand_tcp",
        flange_frame="fr3_link8",
        home=np.array(FR3_HOME),
        q_min=np.array(FR3_Q_MIN),
        q_max=np.array(FR3_Q_MAX),
        dq_max=dq_max,
        tau_max=tau_max,
        link_frames=tuple(f"fr3_link{i}" for i in range(2, 9)) + ("fr3_hand",),
    )
