"""The robot's gripper, as an :class:`~vilc.client.arm.Arm` offers it (``arm.gripper``)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from vilc.protocol import robot_pb2

if TYPE_CHECKING:
    from vilc.client.link import ArmLink


class ArmGripper:
    """The robot's gripper. Each call blocks until the hand is done and returns the width [m] it ended at;
    a refused or failed command raises Refused with the reason."""

    TIMEOUT_S = 60.0  # homing a Franka Hand takes seconds

    def __init__(self, arm: ArmLink) -> None:
        self._arm = arm

    def homing(self) -> float:
        """Home the hand (a full open and close that calibrates its width); the width it ended at [m]."""
        return self._arm._robot_op(robot_pb2.RobotRequest(gripper_homing=robot_pb2.GripperHoming()),
                                   self.TIMEOUT_S).gripper_width

    def move(self, width: float, speed: float = 0.05) -> float:
        """Move the fingers to ``width`` [m] at ``speed`` [m/s]; the width reached [m]. Raises Refused when
        a number is out of the hand's range or something stops the fingers short."""
        req = robot_pb2.RobotRequest(gripper_move=robot_pb2.GripperMove(width=width, speed=speed))
        return self._arm._robot_op(req, self.TIMEOUT_S).gripper_width

    def grasp(self, width: float, force: float = 20.0, speed: float = 0.05, epsilon_inner: float = 0.005,
              epsilon_outer: float = 0.005) -> float:
        """Close to ``width`` [m] at ``speed`` [m/s] and hold with ``force`` [N]; succeeds when the width
        ends in [width - epsilon_inner, width + epsilon_outer] [m]. The width reached [m]; raises Refused
        with the reason when the grasp failed."""
        req = robot_pb2.RobotRequest(gripper_grasp=robot_pb2.GripperGrasp(
            width=width, speed=speed, force=force, epsilon_inner=epsilon_inner, epsilon_outer=epsilon_outer))
        return self._arm._robot_op(req, self.TIMEOUT_S).gripper_width

    @property
    def width(self) -> float:
        """The width of the newest state [m] (non-blocking)."""
        return self._arm.state.gripper_width
