"""Is Cartesian impedance *with inertia shaping* (2.11–2.12) stable here, and under which gains?

The thesis found it unstable on the real arm. Shaping the inertia feeds the estimated external wrench
back — h_c = Lambda K_M^-1 (K dx + D dv - h_e) + h_e — with a gain (I - Lambda K_M^-1) on h_e, and h_e
is an estimate (momentum observer, 150 rad/s, from noisy joint torques). The lighter the shaped
inertia K_M against the arm's own Lambda, the larger that gain on a lagged, noisy signal.

For each ratio r (K_M = r diag(Lambda) at the trial's posture) and each sensor-noise level, two
lockstep trials (the same numbers every run), with K = 500 N/m, 50 Nm/rad and damping
d = 2 sqrt(k m_K) — critical for the shaped closed loop (2.13):

* free space: a 1 cm step, then a 10 N push on the end effector for a second (a force source).
  Stable: the push deflects by F/K = 20 mm and stays there (peak-to-peak over its last 300 ms
  under 2 mm), the error never grows past 5 cm;
* stiff contact: from 1 cm above the table, a target 1 cm *into* it (K dz = 5 N). Stable: the
  fingers stay on the table (under 2 % of the last 1.5 s below 0.5 N) with a steady force (standard
  deviation under 1 N).

Either trial fails on torque clamps or a failed skill.
"""

from __future__ import annotations

import numpy as np

from vilc.client import Arm, Contact, Sim
from vilc.client.errors import SkillFailed
from vilc.tools.embedded import EmbeddedServer

RATIOS = (4.0, 1.0, 0.25, 0.1, 0.03, 0.01)
# the simulated sensors and model: ideal, then the Panda's joint-torque noise and a 10 % inertia error
CONDITIONS = {"ideal": ("mujoco.noise.tau_J_std=0", "mujoco.inertia_mismatch=0"),
              "noise 0.05 Nm, inertia error 10 %": ("mujoco.noise.tau_J_std=0.05", "mujoco.inertia_mismatch=0.1")}
K = np.array([500.0] * 3 + [50.0] * 3)
STEP_M = 0.01
PUSH_N = 10.0
DIVERGED_M = 0.05
PRESS_M = 0.01  # target depth into the table


def _shaped_stream(arm: Arm, ratio: float):
    """A shaped-inertia impedance stream with K_M = ratio diag(Lambda) at the current posture."""
    lam = arm.state.Lambda_diag.copy()  # filled while a Cartesian skill (the idle hold's predecessor) ran
    K_M = ratio * lam
    return arm.start_impedance_stream(stiffness=K, damping=2.0 * np.sqrt(K * K_M), inertia_shaping=True,
                                      inertia=K_M, timeout_s=30.0)


def _verdict(arm: Arm, result: dict, done, safety0: dict) -> None:
    result["torque_clamps"] = int(arm.state.safety["torque_clamp"] - safety0["torque_clamp"])
    if done is not None and done.state == "failed":
        result.update(stable=False, reason=f"skill failed: {done.detail}")
    elif result["torque_clamps"] > 0:
        result.update(stable=False, reason=f"{result['torque_clamps']} torque clamps")


def _shaped_trial(arm: Arm, sim: Sim, ratio: float, offset: tuple[int, float], script) -> tuple:
    """Hold the clock, start the shaped stream, send a target moved by ``offset`` (axis, metres), run
    ``script(clock)``; returns (history from the target on, the target, its first seq, the skill's
    result, the safety counters before)."""
    with sim.lockstep(arm) as clock:
        stream = _shaped_stream(arm, ratio)
        clock.follow(stream)
        clock.step(50)
        target = arm.get_pose()
        target[offset[0], 3] += offset[1]
        seq0, safety0 = arm.state.seq, dict(arm.state.safety)
        stream.send(target)
        script(clock)
        done = arm.skill_result(stream.skill_id)
        cols = arm.history(since_seq=seq0 + 1)
        stream.close()
        clock.step(5)
    return cols, target, seq0, done, safety0


def _free_space(arm: Arm, sim: Sim, ratio: float) -> dict:
    sim.reset()
    arm.goto_pose(arm.get_pose(), duration=0.5)  # a Cartesian skill, so that Lambda is in the state

    def script(clock) -> None:
        clock.step(2000)  # the step
        sim.apply_wrench([0, 0, -PUSH_N, 0, 0, 0], "ee", duration=1.0)
        clock.step(1500)  # the push, then its release

    cols, target, seq0, done, safety0 = _shaped_trial(arm, sim, ratio, (0, STEP_M), script)
    result = {"stable": True, "reason": ""}
    p = cols["O_T_EE"][:, 12:15] - target[:3, 3]
    err = np.linalg.norm(p, axis=1)
    step = cols["seq"] < seq0 + 2001
    late_push = (cols["seq"] >= seq0 + 2701) & (cols["seq"] < seq0 + 3001)
    result.update(step_overshoot=float(max(0.0, p[step, 0].max() / STEP_M)),
                  push_deflection_mm=float(-p[late_push, 2][-100:].mean() * 1e3),
                  push_peak_to_peak_mm=float(np.ptp(p[late_push, 2]) * 1e3),
                  max_error_mm=float(err.max() * 1e3))
    _verdict(arm, result, done, safety0)
    if result["stable"] and err.max() > DIVERGED_M:
        result.update(stable=False, reason=f"error grew to {err.max() * 1e3:.0f} mm")
    elif result["stable"] and result["push_peak_to_peak_mm"] > 2.0:
        result.update(stable=False, reason=f"oscillates under the push ({result['push_peak_to_peak_mm']:.1f} mm p-p)")
    return result


def _table_height(arm: Arm, sim: Sim) -> float:
    """Where the fingers touch the table, found by moving down until the contact force reaches 5 N."""
    sim.reset()
    arm.goto_pose_delta([0, 0, -0.7], duration=7.0, termination=Contact(force=5.0), name="find_table")
    return float(arm.get_pose()[2, 3])


def _contact(arm: Arm, sim: Sim, ratio: float, z_table: float) -> dict:
    sim.reset()
    above = arm.get_pose().copy()
    above[2, 3] = z_table + 0.01
    arm.goto_pose(above, duration=4.0, name="above_table")
    cols, _, _, done, safety0 = _shaped_trial(arm, sim, ratio, (2, -0.01 - PRESS_M), lambda clock: clock.step(4000))
    arm.goto_pose(above, duration=1.0, name="lift")
    result = {"stable": True, "reason": ""}
    force = -cols["O_F_ext_hat_K"][:, 2]  # the table pushes the fingers up: the exerted force reads -z
    late = cols["seq"] > cols["seq"][-1] - 1500
    result.update(contact_force_n=float(force[late].mean()), contact_force_std_n=float(force[late].std()),
                  lost_contact=float(np.mean(force[late] < 0.5)), expected_force_n=float(K[2] * PRESS_M))
    _verdict(arm, result, done, safety0)
    if result["stable"] and result["lost_contact"] > 0.02:
        result.update(stable=False, reason=f"bounces: off the table {result['lost_contact'] * 100:.0f} % of the time")
    elif result["stable"] and result["contact_force_std_n"] > 1.0:
        result.update(stable=False, reason=f"chatters: force std {result['contact_force_std_n']:.1f} N")
    return result


def run(ratios=RATIOS, conditions=tuple(CONDITIONS)) -> dict:
    rows = []
    for condition in conditions:
        extra = [arg for setting in CONDITIONS[condition] for arg in ("--set", setting)]
        with EmbeddedServer(clock="lockstep", extra=extra) as server:
            with Arm(connect=server.endpoint) as arm, Sim(connect=server.endpoint) as sim:
                z_table = _table_height(arm, sim)
                for r in ratios:
                    row = {"ratio": r, "condition": condition}
                    for name, trial, args in (("free", _free_space, (r,)), ("contact", _contact, (r, z_table))):
                        try:
                            row[name] = trial(arm, sim, *args)
                        except SkillFailed as exc:
                            row[name] = {"stable": False, "reason": str(exc)}
                    rows.append(row)
    return {"description": __doc__.strip().splitlines()[0], "stiffness": K.tolist(), "rows": rows}


def markdown(study: dict) -> str:
    nan = float("nan")
    lines = ["| K_M / diag(Λ) | sensors, model | free space | push deflection [mm] (F/K = 20) | contact | "
             "contact force [N] (K·1 cm = 5) mean / std | off the table | why not |",
             "|---|---|---|---|---|---|---|---|"]
    for r in study["rows"]:
        f, c = r["free"], r["contact"]
        why = "; ".join(x for x in (f["reason"], c["reason"]) if x)
        lines.append(f"| {r['ratio']:g} | {r['condition']} | {'stable' if f['stable'] else '**unstable**'} | "
                     f"{f.get('push_deflection_mm', nan):.1f} | {'stable' if c['stable'] else '**unstable**'} | "
                     f"{c.get('contact_force_n', nan):.1f} / {c.get('contact_force_std_n', nan):.2f} | "
                     f"{c.get('lost_contact', nan) * 100:.0f} % | {why} |")
    return "\n".join(lines)
