"""The Duplo experiment: the whole pipeline at a small size, a varying true stiffness profile that the
improved variant recovers, and the learning's error cases."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytestmark = pytest.mark.slow  # each runs the pipeline: tens of seconds

torch = pytest.importorskip("torch")

from vilc.client import Arm, Sim  # noqa: E402
from vilc.client.learning import dataset as D  # noqa: E402
from vilc.client.learning import models as M  # noqa: E402
from vilc.client.learning import train as T  # noqa: E402
from vilc.tools.duplo import experiment  # noqa: E402
from vilc.tools.duplo import pipeline as P  # noqa: E402
from vilc.tools.embedded import EmbeddedServer  # noqa: E402

PROFILE_RTOL = 0.10  # the bound on the relative RMSE of the recovered profile


@pytest.mark.timeout(600)
def test_the_pipeline_at_a_small_size(tmp_path):
    cfg = experiment.ExperimentConfig(demos=1, seed=3, out=tmp_path / "run", epochs=3, online_runs=1, quiet=True)
    results = experiment.run(cfg)
    saved = json.loads((tmp_path / "run" / "results.json").read_text())
    assert saved["execution"]["runs"] == 2 and saved["execution"]["success_rate"] == 1.0
    rows = {(r["model"], r["variant"], r["demos"]) for r in saved["offline"]}
    assert rows == {(m, v, 1) for m in ("32x16", "256x128x64") for v in ("faithful", "improved")}
    for r in saved["offline"]:
        for key in ("force_mse", "stiffness_mse", "stiffness_mse_identifiable"):
            assert np.isfinite(r[key]["train"]) and np.isfinite(r[key]["val"])
        assert r["train_time_s"] > 0
    modes = {r["mode"]: r for r in saved["online"]}
    assert set(modes) == {"constant", "server", "client"}
    assert modes["server"]["model_p99_us"] > 0
    assert modes["server"]["success_rate"] == 1.0 and modes["constant"]["success_rate"] == 1.0
    assert (tmp_path / "run" / "plots" / modes["server"]["plot"]).stat().st_size > 10_000
    report = (tmp_path / "run" / "report.md").read_text()
    assert "Table 5.4" in report and "8.4e+04" in report  # the thesis's numbers beside ours
    for name in results["plots"]:
        assert (tmp_path / "run" / "plots" / name).stat().st_size > 10_000
    # the exported model equals PyTorch's on recorded inputs, in float64
    from vilc.client.learning import export
    from vilc.server.skills.control.learned import MLP

    ds = D.from_recording(tmp_path / "run" / "recordings" / "execution_00.mcap")
    net = M.StiffnessNet((32, 16), ds.features.mean(axis=0), ds.features.std(axis=0) + 1e-6, z_clip=5.0)
    mlp = MLP(export.to_proto(net))
    with torch.no_grad():
        ref = net.double()(torch.from_numpy(ds.features.astype(np.float64))).numpy()
    got = np.array([mlp(f).copy() for f in ds.features])
    assert ds.features.shape[0] > 500 and np.ptp(ref, axis=0).min() > 1.0  # real, varying outputs
    assert np.abs(ref - got).max() <= 1e-9


# timings, and the pictures (a renderer slow to start on a loaded machine gives none): not seeded results
TIMINGS = {"wall_time_s", "timings", "train_time_s", "tick_p99_us", "model_p99_us", "model_p99_max_us", "pictures"}


def _without_timings(node, out: str):
    """results.json with its timings dropped and the run's folder taken out of its paths."""
    if isinstance(node, dict):
        return {k: _without_timings(v, out) for k, v in node.items() if k not in TIMINGS}
    if isinstance(node, list):
        return [_without_timings(v, out) for v in node]
    return node.replace(out, "OUT") if isinstance(node, str) else node


@pytest.mark.timeout(900)
def test_two_workers_give_the_results_of_one_bit_for_bit(tmp_path):
    saved = {}
    for n in (1, 2):
        out = tmp_path / f"w{n}"
        cfg = experiment.ExperimentConfig(demos=1, seed=5, out=out, epochs=2, models=("32x16",), online_runs=3,
                                          quiet=True, workers=n)
        experiment.run(cfg)
        raw = json.loads((out / "results.json").read_text())
        assert raw["timings"]["workers"] == n
        saved[n] = _without_timings(raw, str(out))
    assert saved[1]["execution"]["runs"] == 2 and len(saved[1]["online"][0]["detail"]) == 3
    assert saved[2] == saved[1]  # floats compared exactly: json keeps every bit of a float64


def _soft_in_contact(t, state) -> np.ndarray:
    """The true profile: 1100 N/m in free space, 400 N/m once the contact force exceeds a few newtons."""
    f = float(np.linalg.norm(state.O_F_ext_hat_K[:3]))
    s = float(np.clip((f - 2.0) / 4.0, 0.0, 1.0))
    s = s * s * (3 - 2 * s)
    return np.full(3, 1100.0 - 700.0 * s)


@pytest.fixture(scope="module")
def duplo_rig():
    with EmbeddedServer(clock="lockstep", scene="duplo", seed=11) as server:
        with Arm(connect=server.endpoint) as arm, Sim(connect=server.endpoint) as sim:
            yield arm, sim


@pytest.mark.timeout(900)
def test_a_varying_profile_is_recovered_by_the_improved_variant(duplo_rig, tmp_path):
    arm, sim = duplo_rig
    paths = []
    with sim.lockstep(arm, chunk=25) as clock:
        sim.reset()
        task = P.Task.from_sim(arm, sim)
        for i in range(4):
            demo = P.teach(arm, sim, clock, task, i, seed=500 + i)
            assert demo.success
            ex = P.execute(arm, sim, demo, tmp_path / f"profile_{i}.mcap", stiffness=_soft_in_contact)
            paths.append(ex.recording)
    ds = D.from_recordings(paths)
    # the controller really used a varying stiffness (the simulator records it)
    assert ds.k_true[:, 2].max() > 1000 and ds.k_true[:, 2].min() < 500
    train_ds, val_ds = ds.subset(range(3)), ds.subset([3])
    result = T.train(train_ds, val_ds, "32x16", M.variant("improved"), epochs=100, seed=0, threads=1)
    for part in (train_ds, val_ds):
        rmse = np.sqrt(T.stiffness_mse(result.net, part, identifiable_only=True))
        rel = rmse / part.k_true[part.identifiable()].mean()
        assert rel <= PROFILE_RTOL, f"relative RMSE {rel:.3f} on identifiable samples"


@pytest.mark.timeout(300)
def test_learning_refuses_bad_data(duplo_rig, tmp_path):
    with pytest.raises(D.DatasetError, match="empty dataset"):
        D.from_recordings([])
    bad = tmp_path / "broken.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + bytes(100))
    with pytest.raises(D.DatasetError, match="broken.mcap"):
        D.from_recordings([bad])
    arm, sim = duplo_rig
    with sim.lockstep(arm, chunk=25) as clock:
        sim.reset()
        task = P.Task.from_sim(arm, sim)
        demo = P.teach(arm, sim, clock, task, 0, seed=77)
        ex = P.execute(arm, sim, demo, tmp_path / "one.mcap")
    ds = D.from_recording(ex.recording)
    ds.features[12, 14] = np.nan
    with pytest.raises(D.DatasetError, match=r"one.mcap: row 12 \(features\) is not finite"):
        D.check(ds)
    # a recording without a playback skill
    no_playback = tmp_path / "idle.mcap"
    with arm.record(no_playback):
        arm.wait_for_state(arm.state.seq + 200)
    with pytest.raises(D.DatasetError, match="no pose playback skill"):
        D.from_recording(no_playback)
    # training that diverges stops with an error, never a silent model
    good = D.from_recording(ex.recording)
    explode = M.Variant("explode", False, False, 0.0, 64, 1e30, False, 0.0)  # float32 overflows within steps
    with pytest.raises(T.TrainingError, match="NaN/inf"):
        T.train(good, None, "32x16", explode, epochs=5)
