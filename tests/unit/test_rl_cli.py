"""``vilc rl``'s arguments are checked before anything starts: a bad one exits at once (argparse's
status 2) with a message that names the option and the reason, where it used to fail with a traceback,
or minutes in, after the imitation and the sweep."""

from __future__ import annotations

import pytest
from vilc.tools.bench.calibrate import cpu_times, steal
from vilc.tools.rl import run as R


@pytest.mark.parametrize("args, says", [
    (["--sweep", "abc"], "--sweep 'abc': comma-separated stiffnesses"),
    (["--sweep", "300,-800"], "each stiffness must be a positive number"),
    (["--sweep", "300,nan,800"], "each stiffness must be a positive number"),
    (["--sweep", "300,2000"], "--sweep must include 800"),
    (["--runs", "0"], "--runs 0: must be at least 1"),
    (["--steps", "-5"], "--steps -5: must be at least 1"),
    (["--envs", "0"], "--envs 0: must be at least 1"),
    (["--eval-workers", "0"], "--eval-workers 0: must be at least 1"),
    (["--rate-hz", "5"], "--rate-hz 5: the policy runs at 20..100 Hz"),
    (["--offset-z", "0.2"], "--offset-z 0.2: the vertical offset's range is 0..0.05 m"),
    (["--offset-z", "0", "--offset-lifts"], "--offset-lifts needs a vertical offset"),
])
def test_a_bad_argument_exits_at_once_naming_the_option(args, says, capsys, monkeypatch, tmp_path):
    monkeypatch.setattr(R, "run", lambda cfg: pytest.fail("run() started with a bad argument"))
    with pytest.raises(SystemExit) as e:
        R.main([*args, "--out", str(tmp_path)])
    assert e.value.code == 2
    assert says in capsys.readouterr().err


def test_good_arguments_reach_the_run_as_given(monkeypatch, tmp_path):
    seen = []
    monkeypatch.setattr(R, "run", lambda cfg: seen.append(cfg) or {"targets": []})
    assert R.main(["--sweep", "300,800", "--runs", "2", "--offset-z", "0.03", "--out", str(tmp_path)]) == 0
    assert R.main(["--offset-z", "0.03", "--offset-lifts", "--out", str(tmp_path)]) == 0
    press, lifts = seen
    assert press.sweep == (300.0, 800.0) and press.runs == 2 and press.offset_m == (0.0, 0.0, 0.03)
    assert press.offset_max == R.RLConfig.offset_max and press.offset_max[2] == 0.0  # it only presses
    assert lifts.offset_max is None and lifts.sweep == R.SWEEP


def test_the_training_time_is_reported_beside_the_cpu_steal(tmp_path):
    """On a virtual machine the training's wall time scales with the hypervisor's steal, so the target's
    line gives the share measured over the training (``/proc/stat``'s steal column)."""
    assert steal((100, 1_000), (400, 2_000)) == pytest.approx(0.3)
    assert steal(None, (400, 2_000)) is None and steal((1, 10), (1, 10)) is None
    stolen, total = cpu_times()
    assert 0 <= stolen <= total and total > 0
    training = {"wall_s": 2168.0, "steps": 122_880, "load": "4.25", "cpu_steal": 0.31}
    rows = {n: {"success_rate": 1.0, "peak_force_n": 20.0, "deviation_m": 0.006, "tick_p99_us": 100.0,
                "model_p99_us": 10.0, "controller": n} for n in ("rl", "best_constant", "constant_800")}
    line = next(t for t in R.targets(rows, [], R.RLConfig(out=tmp_path), training) if t["target"].startswith("training"))
    assert line["measured"] == "36.1 min, 122880 steps (load 4.25, CPU steal 31 %)" and not line["met"]
    del training["cpu_steal"]
    line = next(t for t in R.targets(rows, [], R.RLConfig(out=tmp_path), training) if t["target"].startswith("training"))
    assert line["measured"] == "36.1 min, 122880 steps (load 4.25)"
