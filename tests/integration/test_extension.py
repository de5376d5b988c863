"""A controller added by one module plus its proto message (tests/plugins/joint_spring.py), loaded with
``vilc-server --plugin``, driven by a client through the generic skill API over 127.0.0.1."""

from __future__ import annotations

import numpy as np
import pytest

from tests.plugins import joint_spring_pb2
from vilc.client import Arm, Refused, Sim, TimeLimit, skill_request
from vilc.protocol import skill_pb2
from vilc.tools.embedded import EmbeddedServer


@pytest.mark.timeout(180)
def test_a_client_drives_an_extension_controller_and_its_hold():
    with EmbeddedServer(clock="lockstep", extra=["--plugin", "tests.plugins.joint_spring"]) as server, \
            Arm(connect=server.endpoint) as arm, Sim(connect=server.endpoint) as sim:
        with sim.lockstep(arm) as stepper:
            q0 = arm.get_joints()
            target = q0 + np.array([0.25, 0.0, 0.0, 0.2, 0.0, 0.0, 0.0])
            spring = joint_spring_pb2.JointSpring(q=target.tolist(), stiffness=60, damping=12)
            result = arm.run_skill(skill_request(skill_pb2.Hold(), spring, TimeLimit(0.2), name="spring"), timeout=60)
            assert result.state == "done" and result.reason == "time", result
            assert result.name == "spring"
            assert np.abs(arm.get_joints() - target).max() > 0.05  # not there yet when it ended
            stepper.step(4000)  # the idle hold is the spring's own: the arm keeps going to its target
            assert np.abs(arm.get_joints() - target).max() < 0.01, arm.get_joints() - target
        with pytest.raises(Refused) as err:
            arm.run_skill(skill_request(skill_pb2.Hold(), joint_spring_pb2.JointSpring(q=target.tolist(), stiffness=-1)))
        assert err.value.field == "start.custom_controller.stiffness" and "(0, 500]" in err.value.reason
