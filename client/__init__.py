"""vilc.client — the SDK a researcher scripts against.

>>> from vilc.client import Arm, Sim
"""

from vilc.client.arm import Arm
from vilc.client.errors import NotInControl, ProtocolError, Refused, ServerGone, SkillFailed, Timeout, VilcError
from vilc.client.requests import skill_request
from vilc.client.sim import Sim
from vilc.client.state import ArmState, SkillResult
from vilc.client.terminations import Contact, FinalJoints, FinalPose, StreamTimeout, TimeLimit, VirtualWalls

__all__ = [
    "Arm", "Sim", "ArmState", "SkillResult",
    "VilcError", "Refused", "NotInControl", "Timeout", "ServerGone", "ProtocolError", "SkillFailed",
    "TimeLimit", "FinalJoints", "FinalPose", "Contact", "StreamTimeout", "VirtualWalls", "skill_request",
]
