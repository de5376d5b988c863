"""Sample messages of every top-level type, built deterministically, and their golden encodings.

    python -m tests.golden.samples --write    # after an intended protocol change: rewrite the golden file

The test suite checks both ways: each sample encodes to its golden bytes, and the golden bytes
decode to the sample — so an accidental change of a field number, type or the fixed State layout
fails on either side.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from vilc.protocol import codec, common_pb2, lease_pb2, model_pb2, sim_pb2, skill_pb2, state_pb2, stream_pb2

GOLDEN = Path(__file__).with_name("messages.golden.json")


def _state() -> state_pb2.State:
    enc = codec.StateEncoder()
    rng = np.random.default_rng(7)
    for name, view in enc.views.items():
        if name == "protocol_version":
            continue
        if view.dtype.kind == "f":
            view[:] = np.round(rng.normal(size=view.size), 6)
        elif name == "skill_state":
            view[0] = common_pb2.SKILL_RUNNING
        else:
            view[:] = rng.integers(1, 1000, size=view.size)
    return state_pb2.State.FromString(enc.tobytes())


def samples() -> dict[str, object]:
    pose = common_pb2.Pose(position=[0.5, 0.0, 0.3], quaternion=[0.0, 1.0, 0.0, 0.0])
    start = skill_pb2.SkillRequest(
        name="press", min_jerk_pose=skill_pb2.MinJerkPose(goal=pose, duration=2.5),
        cartesian_impedance=skill_pb2.CartesianImpedance(stiffness=[800, 800, 800, 30, 30, 30], damping_ratio=0.9,
                                                         nullspace=skill_pb2.NullSpace(stiffness=[10.0])))
    start.termination.CopyFrom(skill_pb2.Termination(any=skill_pb2.TerminationList(items=[
        skill_pb2.Termination(contact=skill_pb2.Contact(wrench=[0, 0, 15, 0, 0, 0])),
        skill_pb2.Termination(time=skill_pb2.TimeLimit(buffer_s=1.0))])))
    return {
        "state": _state(),
        "skill_start": skill_pb2.SkillCommand(start=start),
        "skill_stop": skill_pb2.SkillCommand(stop=skill_pb2.StopSkill(skill_id=3)),
        "skill_reply": skill_pb2.SkillReply(skill_id=3),  # a refusal is a Refusal in an error reply (below)
        "status": skill_pb2.StatusUpdate(skill=skill_pb2.SkillStatus(
            skill_id=3, name="press", state=common_pb2.SKILL_DONE, reason=common_pb2.TERMINATION_CONTACT_WRENCH,
            detail="|fz| = 15.2", start_seq=100, end_seq=2100, time=2.1)),
        "stream": stream_pb2.StreamTarget(skill_id=3, sender=0x1234ABCD, seq=42, sent_time=1.5e9, pose=pose,
                                          stiffness=[500, 500, 500, 30, 30, 30]),
        "stream_offset": stream_pb2.StreamTarget(skill_id=3, sender=0x1234ABCD, seq=43, sent_time=1.5e9,
                                                 stiffness=[2400, 2400, 600, 30, 30, 30], pose_offset=[0.0, 0.0, -0.03]),
        "history_request": state_pb2.HistoryRequest(seconds=10.0),
        "sim_step": sim_pb2.SimRequest(step=sim_pb2.Step(ticks=10, sync=[sim_pb2.StreamSync(sender=5, seq=9)])),
        "sim_wrench": sim_pb2.SimRequest(apply_wrench=sim_pb2.ApplyWrench(wrench=[0, 0, -10, 0, 0, 0], frame="ee",
                                                                           duration=0.5)),
        "server_info": common_pb2.ServerInfo(robot="panda", backend="mujoco", clock="lockstep", version="0.1.0",
                                             config_json="{}", tick_s=0.001),
        "lease_take": lease_pb2.LeaseRequest(take=lease_pb2.TakeControl(force=True)),
        "lease_status": skill_pb2.StatusUpdate(lease=lease_pb2.LeaseStatus(
            event=lease_pb2.LEASE_LOST, previous=lease_pb2.LeaseHolder(client_id="ws1.4242.0badcafe", host="ws1",
                                                                       pid=4242, since=1.7e9),
            detail="the running skill stopped; the arm holds")),
        "refusal": common_pb2.Refusal(field="seconds", reason="-1.0 is negative; it must be >= 0"),
        "model": model_pb2.ImpedanceModel(
            name="tiny", input_names=["x"], input_mean=[0.1], input_std=[2.0], orientation_reference=[1, 0, 0, 0],
            layers=[model_pb2.DenseLayer(in_features=1, out_features=2, weight=[0.5, -0.5], bias=[0.0, 0.1],
                                         activation=model_pb2.ACTIVATION_SIGMOID)], k_min=0.1, k_max=1500.0,
            content_hash="00"),
        "model_residual": model_pb2.ImpedanceModel(
            name="tiny+rl", k_min=0.0, k_max=1500.0, content_hash="00",
            residual=model_pb2.ResidualPolicy(
                input_mean=[0.5] * 19, input_std=[0.1] * 19, input_clip=5.0, action_clip=1.0, log_range=1.0986,
                phase_duration_s=6.49, offset_range=[0.0, 0.0, 0.05],
                layers=[model_pb2.DenseLayer(in_features=19, out_features=6, weight=[0.0] * 114,
                                             bias=[0.1, 0.0, -0.1, 0.0, 0.0, -0.5],
                                             activation=model_pb2.ACTIVATION_IDENTITY)])),
        "model_residual_press": model_pb2.ImpedanceModel(
            name="tiny+rl press", k_min=0.0, k_max=1500.0, content_hash="00",
            residual=model_pb2.ResidualPolicy(
                input_mean=[0.5] * 19, input_std=[0.1] * 19, input_clip=5.0, action_clip=1.0, log_range=1.0986,
                phase_duration_s=6.49, offset_range=[0.0, 0.0, 0.05], offset_max=[0.05, 0.05, 0.0],
                layers=[model_pb2.DenseLayer(in_features=19, out_features=6, weight=[0.0] * 114,
                                             bias=[0.1, 0.0, -0.1, 0.0, 0.0, -0.5],
                                             activation=model_pb2.ACTIVATION_IDENTITY)])),
    }


def encode_all() -> dict[str, dict[str, str]]:
    out = {}
    for name, msg in samples().items():
        out[name] = {"type": msg.DESCRIPTOR.full_name, "hex": codec.encode(msg).hex()}
    return out


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--write", action="store_true")
    if p.parse_args().write:
        GOLDEN.write_text(json.dumps(encode_all(), indent=1) + "\n")
        print(f"wrote {GOLDEN}")


if __name__ == "__main__":
    main()
