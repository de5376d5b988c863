"""The learned impedance in the server's realtime 1 kHz loop, and a bad model refused over the wire."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from vilc.client import Arm, Refused  # noqa: E402
from vilc.client.learning import export  # noqa: E402
from vilc.client.learning import models as M  # noqa: E402
from vilc.protocol import codec  # noqa: E402
from vilc.tools.embedded import EmbeddedServer  # noqa: E402


@pytest.mark.timeout(180)
@pytest.mark.realtime
def test_the_loop_keeps_1_khz_with_the_model_in_it():
    torch.manual_seed(0)
    net = M.StiffnessNet(M.architecture("32x16"), np.zeros(18), np.ones(18), z_clip=4.0)
    model = export.to_proto(net)
    with EmbeddedServer(clock="realtime") as server, Arm(connect=server.endpoint) as arm:
        T = arm.get_pose()
        path = np.repeat(T[None], 400, axis=0)
        path[:, 1, 3] += 0.03 * np.sin(np.linspace(0, 2 * np.pi, 400))
        t0 = time.monotonic()
        result = arm.execute_pose_trajectory(path, 100.0, learned_model=model)
        wall = time.monotonic() - t0
        cols = arm.history(since_seq=result.start_seq, until_seq=result.end_seq - 1)
    ticks = cols["seq"].size
    assert result.state == "done" and ticks >= 3990
    rate = (ticks - 1) / (cols["wall_time"][-1] - cols["wall_time"][0])
    assert abs(rate - 1000.0) < 20.0, f"{rate:.1f} Hz"
    assert wall >= 3.9  # realtime: the 4 s trajectory took 4 s
    misses = int(cols["deadline_misses"][-1] - cols["deadline_misses"][0])
    # A sanity bound; `vilc bench model` measures the misses beside the empty loop's. The ticks that catch
    # up after the machine held the loop up count: 1-3 % of them with both cores busy here, 4-12 % with
    # server, client and pytest in one CPU's worth of quota (vilc.tools.throttle --cpus 1.0). A model that
    # overran its slot would miss nearly every tick; the tick itself must fit its slot with room to spare.
    assert misses < 0.2 * ticks, f"{misses} deadline misses in {ticks} ticks"
    assert np.percentile(cols["compute_ns"], 99) < 500_000
    assert np.all(cols["model_ns"] > 0)
    assert np.percentile(cols["model_ns"], 50) < 200_000  # sanity only
    K = cols["K"][:, [0, 7, 14]]
    assert np.all((K >= 100.0 - 1e-9) & (K <= 1500.0 + 1e-9))


@pytest.mark.timeout(120)
def test_a_bad_model_is_refused_with_its_field():
    net = M.StiffnessNet(M.architecture("32x16"))
    model = export.to_proto(net)
    model.layers[0].weight[7] = math.inf
    model.content_hash = codec.model_hash(model)
    with EmbeddedServer(clock="lockstep") as server, Arm(connect=server.endpoint) as arm:
        with pytest.raises(Refused) as err:
            arm.execute_pose_trajectory(arm.get_pose()[None], 100.0, learned_model=model)
        assert err.value.field == "start.learned_impedance.model.layers[0].weight[7]"
        assert "not finite" in err.value.reason
