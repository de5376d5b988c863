"""The robot state as a client sees it: numpy arrays with libfranka's names, decoded from State."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vilc.protocol import common_pb2, geometry, skill_pb2, state_pb2


@dataclass(frozen=True)
class ArmState:
    """One tick of the server, as numpy. Frames: base frame O; units SI; shapes in brackets.

    Its arrays are read-only: one ArmState is shared by every reader of ``arm.state``, and
    ``arm.get_joints()`` and ``arm.get_pose()`` hand out these very arrays, uncopied (copy one to
    change it; writing to it raises ValueError)."""

    seq: int  # tick sequence number
    time: float  # robot time [s]
    wall_time: float  # UNIX time at the tick [s]
    q: np.ndarray  # [rad] (7,)
    dq: np.ndarray  # [rad/s] (7,)
    tau_J: np.ndarray  # measured joint torque, gravity included [Nm] (7,)
    tau_ext_hat: np.ndarray  # estimated external torque, libfranka sign [Nm] (7,)
    O_T_EE: np.ndarray  # end-effector pose (4, 4)
    O_F_ext_hat_K: np.ndarray  # estimated wrench the end effector exerts [N, Nm] (6,)
    O_dP_EE: np.ndarray  # end-effector twist (v, w) (6,)
    tau_c: np.ndarray  # commanded torque, gravity excluded [Nm] (7,)
    O_F_c: np.ndarray  # commanded wrench h_c [N, Nm] (6,)
    O_F_coriolis: np.ndarray  # task-space Coriolis compensation [N, Nm] (6,)
    O_T_EE_d: np.ndarray  # desired pose (4, 4); NaN when the skill is in joint space
    q_d: np.ndarray  # desired joints (7,); NaN when the skill is Cartesian
    K: np.ndarray  # Cartesian stiffness (6, 6)
    D: np.ndarray  # Cartesian damping (6, 6)
    K_q: np.ndarray  # joint stiffness (7,)
    D_q: np.ndarray  # joint damping (7,)
    skill_id: int
    skill_state: str  # "idle", "running", "done", ...
    compute_ns: int  # the tick's compute time [ns]
    period_ns: int
    deadline_misses: int
    gripper_width: float  # [m]
    safety: dict[str, int]
    Lambda_diag: np.ndarray  # apparent mass per axis [kg, kg m²] (6,), 0 unless a Cartesian controller ran

    def __post_init__(self) -> None:
        for value in self.__dict__.values():
            if isinstance(value, np.ndarray):
                value.flags.writeable = False

    @property
    def position(self) -> np.ndarray:
        """End-effector position [m] (3,)."""
        return self.O_T_EE[:3, 3]

    @property
    def quaternion(self) -> np.ndarray:
        """End-effector orientation (w, x, y, z)."""
        return geometry.matrix_to_quat(self.O_T_EE[:3, :3])

    @classmethod
    def from_message(cls, m: state_pb2.State) -> "ArmState":
        """The ArmState of a decoded State message (arrays read-only; absent ones NaN, zeros or identity)."""
        a = np.asarray
        return cls(
            seq=m.seq, time=m.time, wall_time=m.wall_time, q=a(m.q), dq=a(m.dq), tau_J=a(m.tau_J),
            tau_ext_hat=a(m.tau_ext_hat), O_T_EE=geometry.from_column_major(m.O_T_EE) if len(m.O_T_EE) else np.eye(4),
            O_F_ext_hat_K=a(m.O_F_ext_hat_K), O_dP_EE=a(m.O_dP_EE), tau_c=a(m.tau_c), O_F_c=a(m.O_F_c), O_F_coriolis=a(m.O_F_coriolis),
            O_T_EE_d=geometry.from_column_major(m.O_T_EE_d) if len(m.O_T_EE_d) else np.full((4, 4), np.nan),
            q_d=a(m.q_d), K=a(m.K).reshape(6, 6) if len(m.K) else np.zeros((6, 6)),
            D=a(m.D).reshape(6, 6) if len(m.D) else np.zeros((6, 6)), K_q=a(m.K_q), D_q=a(m.D_q),
            skill_id=m.skill_id, skill_state=skill_state_name(m.skill_state), compute_ns=m.compute_ns,
            period_ns=m.period_ns, deadline_misses=m.deadline_misses, gripper_width=m.gripper_width,
            safety={f.name: getattr(m.safety, f.name) for f in m.safety.DESCRIPTOR.fields},
            Lambda_diag=a(m.Lambda_diag) if len(m.Lambda_diag) else np.zeros(6),
        )


def skill_state_name(value: int) -> str:
    """``common_pb2.SkillState`` value → ``"running"``, ``"done"``, ...; 0 → ``"unknown"``."""
    return common_pb2.SkillState.Name(value).removeprefix("SKILL_").lower() if value else "unknown"


def reason_name(value: int) -> str:
    """``common_pb2.TerminationReason`` value → ``"time"``, ``"contact_wrench"``, ...; 0 → ``""``."""
    return common_pb2.TerminationReason.Name(value).removeprefix("TERMINATION_").lower() if value else ""


@dataclass(frozen=True)
class SkillResult:
    """What became of a skill."""

    skill_id: int
    name: str
    state: str  # "running", "done", "failed", "stopped", "preempted"
    reason: str  # "time", "final_joints", "contact_wrench", ...
    detail: str
    start_seq: int
    end_seq: int
    time: float

    @property
    def finished(self) -> bool:
        """Whether the skill has ended (done, failed, stopped or preempted)."""
        return self.state not in ("running", "unknown")

    @classmethod
    def from_message(cls, s: skill_pb2.SkillStatus) -> "SkillResult":
        """The result a SkillStatus message reports."""
        return cls(s.skill_id, s.name, skill_state_name(s.state), reason_name(s.reason), s.detail, s.start_seq,
                   s.end_seq, s.time)
