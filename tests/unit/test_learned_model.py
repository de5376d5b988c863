"""The exported model against PyTorch, every refusal of a bad model, and the learned-impedance
controller's run-time guards (no PyTorch on the server side of these checks)."""

from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from tests.unit.harness import Harness  # noqa: E402
from vilc.client.learning import export  # noqa: E402
from vilc.client.learning import models as M  # noqa: E402
from vilc.protocol import codec, geometry, model_pb2, skill_pb2  # noqa: E402
from vilc.server.errors import Refusal  # noqa: E402
from vilc.server.skills.control.learned import MLP  # noqa: E402


def _net(arch="32x16", seed=0, clip=4.0):
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    return M.StiffnessNet(M.architecture(arch), rng.normal(size=18), rng.uniform(0.5, 2.0, size=18), z_clip=clip)


@pytest.mark.parametrize("arch", ["32x16", "256x128x64"])
def test_exported_model_matches_pytorch_in_float64(arch, rng):
    net = _net(arch)
    mlp = MLP(export.to_proto(net))
    # inputs as the recordings give them: poses, twists, wrenches (some beyond the clipping range)
    q = rng.normal(size=(200, 4))
    T = geometry.pose_matrix(rng.normal(size=(200, 3)) * 0.2, q / np.linalg.norm(q, axis=1, keepdims=True))
    feats = geometry.impedance_features(T, rng.normal(size=(200, 6)), rng.normal(size=(200, 6)) * 5, np.diag([1.0, -1, -1]))
    with torch.no_grad():
        ref = net.double()(torch.from_numpy(feats)).numpy()
    got = np.array([mlp(f).copy() for f in feats])
    assert np.abs(ref - got).max() <= 1e-9
    # the server computes the features itself, the same way
    for i in range(5):
        assert np.allclose(mlp.features_of(T[i], feats[i, 6:12], feats[i, 12:]), feats[i], atol=1e-12)


def _proto():
    return export.to_proto(_net())


def _refused(model, field, reason):
    with pytest.raises(Refusal) as err:
        MLP(model, (0.0, 3000.0))
    assert err.value.field == field and reason in err.value.reason


def test_a_model_whose_shapes_do_not_chain_is_refused():
    m = _proto()
    m.layers[1].in_features = 31
    m.content_hash = codec.model_hash(m)
    _refused(m, "model.layers[1].in_features", "do not chain")


def test_non_finite_weights_are_refused():
    m = _proto()
    m.layers[0].weight[5] = math.nan
    m.content_hash = codec.model_hash(m)
    _refused(m, "model.layers[0].weight[5]", "not finite")


def test_other_bad_models_are_refused():
    m = _proto()
    m.k_max = 5000.0
    m.content_hash = codec.model_hash(m)
    _refused(m, "model.k_max", "outside the server's translational stiffness bounds")
    m = _proto()
    m.input_std[3] = 0.0
    m.content_hash = codec.model_hash(m)
    _refused(m, "model.input_std[3]", "not a positive spread")
    m = _proto()
    m.layers[-1].activation = model_pb2.ACTIVATION_RELU
    m.content_hash = codec.model_hash(m)
    _refused(m, "model.layers[2].activation", "must be a sigmoid")
    m = _proto()
    m.layers[0].weight[0] += 1.0  # changed after export
    _refused(m, "model.content_hash", "does not match")
    m = _proto()
    del m.layers[-1]
    m.content_hash = codec.model_hash(m)
    _refused(m, "model.layers[1].out_features", "must give 3 stiffnesses")


def _learned_request(model, guard=True):
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1, -1])
    req = skill_pb2.SkillRequest(name="learned", hold=skill_pb2.Hold(),
                                 learned_impedance=skill_pb2.LearnedImpedance(model=model, disable_stability_guard=not guard))
    req.termination.CopyFrom(skill_pb2.Termination(time=skill_pb2.TimeLimit(seconds=1.0)))
    return req


def test_learned_impedance_runs_with_the_guard_and_counts_bad_outputs():
    h = Harness()
    # a model that jumps between soft and stiff with the end-effector height: the guard limits the rise
    m = _proto()
    sid = h.submit(_learned_request(m))
    h.run(200)
    cols = h.columns()
    rows = cols["skill_id"] == sid
    K = cols["K"][rows][:, [0, 7, 14]]
    assert np.all((K >= 0.1) & (K <= 1500.0))
    assert np.all(cols["K"][rows][:, 21] == 30.0)  # rotational stiffness: Table 5.1's constant
    assert np.all(cols["model_ns"][rows] > 0)
    # the guard's condition-1 floor: alpha² m / 4 = 100 N/m with d = 2 sqrt(k)
    assert K.min() >= 100.0 - 1e-9
    # an unusable output (NaN features) keeps the previous stiffness and is counted
    h.backend.state.O_F_ext_hat_K[:] = np.nan
    ctrl = h.engine.current.controller
    before = ctrl.k.copy()
    from vilc.server.skills.base import Desired, Impedance

    imp = Impedance()
    ctrl.impedance(h.engine.ctx, Desired(), imp)
    assert imp.model_fault and np.array_equal(ctrl.k, before)


def test_guard_off_lets_the_learned_stiffness_below_the_floor():
    h = Harness()
    net = _net()
    with torch.no_grad():  # a model that outputs about 50 N/m everywhere
        last = net.linear_layers()[-1]
        last.weight.zero_()
        last.bias.fill_(float(np.log(50 / (1500 - 50))))
    for guard, expect_floor in ((True, True), (False, False)):
        sid = h.submit(_learned_request(export.to_proto(net), guard))
        h.run(50)
        cols = h.columns()
        k = cols["K"][cols["skill_id"] == sid][:, 0]
        assert (k.min() >= 100.0 - 1e-9) == expect_floor
