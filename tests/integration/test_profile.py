"""A playback whose stiffness is a client-side function of time and state, streamed in step with a
held lockstep clock (execute_pose_trajectory with a callable stiffness)."""

from __future__ import annotations

import numpy as np
import pytest

from vilc.client import Arm, Sim
from vilc.tools.embedded import EmbeddedServer


@pytest.mark.timeout(180)
def test_a_stiffness_profile_function_is_streamed_into_the_playback():
    with EmbeddedServer(clock="lockstep") as server, Arm(connect=server.endpoint) as arm, \
            Sim(connect=server.endpoint) as sim:
        with sim.lockstep(arm):
            T0 = arm.get_pose()
            Ts = np.repeat(T0[None], 50, axis=0)
            Ts[:, 2, 3] -= np.linspace(0.0, 0.02, 50)
            result = arm.execute_pose_trajectory(Ts, 100.0, stiffness=lambda t, state: [600 + 400 * (t > 0.2)] * 3,
                                                 profile_rate_hz=100.0)
        assert result.state == "done", result
        K = arm.history(since_seq=result.start_seq, until_seq=result.end_seq)["K"].reshape(-1, 6, 6)
        kx = K[:, 0, 0]
        assert kx[5] == pytest.approx(600.0) and kx[-1] == pytest.approx(1000.0)  # the function's two values
        assert K[-1, 3, 3] == pytest.approx(30.0)  # the rotational stiffness of a profile
        assert np.abs(arm.get_pose()[2, 3] - Ts[-1, 2, 3]) < 0.005
