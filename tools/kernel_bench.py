"""CPU time per tick of each part of the tick, on the compiled and on the reference path.

    python -m vilc.tools.kernel_bench [--repeat 15] [--json out.json]

Thread CPU time (not wall clock: the figures hold on a shared machine), the minimum over ``repeat``
batches, in µs per call. Parts are measured on an in-process server (tests/unit/harness.py's wiring:
the MuJoCo backend, the model, the engine) at its real arrays; whole ticks as ``backend.read()`` (two
physics steps, measurement, momentum observer, model) plus ``engine.tick()``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable

import numpy as np

from vilc.protocol import codec, geometry, model_pb2, skill_pb2
from vilc.server import config as config_mod
from vilc.server import description, kernels
from vilc.server.backends.mujoco import MujocoBackend
from vilc.server.skills import build
from vilc.server.skills.base import Command, Desired, Impedance, StreamSample
from vilc.server.skills.engine import Engine
from vilc.server.telemetry import Telemetry


def cpu_us(fn: Callable[[], object], n: int = 500, repeat: int = 15) -> float:
    """Minimum over ``repeat`` batches of the thread CPU time of one call [µs]."""
    best = math.inf
    for _ in range(repeat):
        t0 = time.thread_time_ns()
        for _ in range(n):
            fn()
        best = min(best, (time.thread_time_ns() - t0) / n / 1e3)
    return best


class Server:
    """The tick's objects on one path, without the network."""

    def __init__(self, mode: str) -> None:
        kernels.configure(mode)
        if mode == "compiled":
            kernels.warm_up()
        self.cfg = config_mod.load(overrides=[{"kernels": mode}])
        self.desc = description.panda()
        self.backend = MujocoBackend(self.desc, self.cfg)
        self.model = self.backend.make_model(self.cfg.mujoco.gripper_width)
        self.statuses: list = []
        self.engine = Engine(self.desc, self.model, self.cfg, Telemetry(5.0, self.cfg.tick_s), self.statuses.append)
        self.ctx = build.BuildContext(self.desc, self.cfg)
        self.state = self.backend.start()
        self.engine.start(self.state)
        self.seq = 0

    def submit(self, request: skill_pb2.SkillRequest) -> int:
        return self.engine.submit(build.build(request, self.ctx))

    def tick(self) -> None:
        self.state = self.backend.read()
        self.backend.write(self.engine.tick(self.state))

    def run(self, n: int) -> None:
        for _ in range(n):
            self.tick()


def model_request(widths: list[int], seed: int = 0) -> skill_pb2.SkillRequest:
    """A hold under learned impedance with a random network of these hidden widths."""
    rng = np.random.default_rng(seed)
    m = model_pb2.ImpedanceModel(name="bench", k_min=100.0, k_max=1500.0, input_clip=4.0)
    m.input_mean[:] = np.zeros(18)
    m.input_std[:] = np.ones(18)
    m.orientation_reference[:] = [0.0, 1.0, 0.0, 0.0]
    w = 18
    for n in [*widths, 3]:
        layer = m.layers.add(in_features=w, out_features=n)
        layer.weight[:] = rng.standard_normal(n * w) / np.sqrt(w)
        layer.bias[:] = rng.standard_normal(n) * 0.1
        layer.activation = model_pb2.ACTIVATION_SIGMOID if n == 3 else model_pb2.ACTIVATION_RELU
        w = n
    m.content_hash = codec.model_hash(m)
    return skill_pb2.SkillRequest(name="learned", hold=skill_pb2.Hold(),
                                  learned_impedance=skill_pb2.LearnedImpedance(model=m))


def scenario(s: Server, name: str) -> Callable[[int], None]:
    """Start scenario ``name``; returns what to do before tick i (feed the stream)."""
    T = s.model.O_T_EE.copy()
    if name == "cartesian":
        r = skill_pb2.SkillRequest(name="c", min_jerk_pose=skill_pb2.MinJerkPose(duration=1000.0),
                                   cartesian_impedance=skill_pb2.CartesianImpedance(stiffness=[1500] * 3 + [100] * 3))
        r.min_jerk_pose.goal.position[:] = T[:3, 3] + [0.0, 0.08, 0.0]
        r.min_jerk_pose.goal.quaternion[:] = geometry.matrix_to_quat(T[:3, :3])
        s.submit(r)
    elif name.startswith("variable"):
        s.submit(skill_pb2.SkillRequest(name="v", pose_stream=skill_pb2.PoseStream(),
                                        cartesian_impedance=skill_pb2.CartesianImpedance(
                                            stiffness=[800] * 3 + [50] * 3, variable=True)))
    elif name == "learned 32x16":
        s.submit(model_request([32, 16]))
    elif name == "learned 256x128x64":
        s.submit(model_request([256, 128, 64]))
    s.run(3)
    sid = s.engine.current.id
    full = name == "variable full K"
    samples = []
    for i in range(64):  # prebuilt: a message every other tick, as a 500 Hz stream
        K = np.diag([800.0, 800.0, 600.0 + 400.0 * math.sin(i * 0.1), 50.0, 50.0, 50.0])
        if full:
            K[0, 1] = K[1, 0] = 50.0
        samples.append((T[:3, 3] + [0.0, 0.01 * math.sin(i * 0.1), 0.0], K))
    seq = [0]

    def feed(i: int) -> None:
        if not name.startswith("variable") or i % 2:
            return
        seq[0] += 1
        p, K = samples[seq[0] % len(samples)]
        s.engine.inbox.offer(StreamSample(sid, 1, seq[0], 0.0, position=p, rotation=T[:3, :3], stiffness=K,
                                          stiffness_diagonal=not full))
    return feed


SCENARIOS = ("joint hold", "cartesian", "variable diagonal K", "variable full K", "learned 32x16",
             "learned 256x128x64")


def whole_ticks(mode: str, repeat: int) -> dict[str, dict[str, float]]:
    """Per scenario: read, tick and their sum [µs of CPU per tick]."""
    out = {}
    for name in SCENARIOS:
        s = Server(mode)
        s.run(30)
        feed = scenario(s, name)
        best_read = best_tick = math.inf
        i = 0
        for _ in range(repeat):
            t_read = t_tick = 0
            for _ in range(200):
                feed(i)
                i += 1
                t0 = time.thread_time_ns()
                state = s.backend.read()
                t1 = time.thread_time_ns()
                tau = s.engine.tick(state)
                t2 = time.thread_time_ns()
                s.backend.write(tau)
                t_read += t1 - t0
                t_tick += t2 - t1
            best_read, best_tick = min(best_read, t_read / 200e3), min(best_tick, t_tick / 200e3)
        out[name] = {"read": best_read, "tick": best_tick, "total": best_read + best_tick}
    return out


def parts(mode: str, repeat: int) -> dict[str, float]:
    """Each part of the tick alone, at a Cartesian skill's arrays [µs per call]."""
    import mujoco

    s = Server(mode)
    s.run(30)
    scenario(s, "cartesian")
    s.run(20)
    e, m, b = s.engine, s.model, s.backend
    ctrl, gen = e.current.controller, e.current.generator
    ctx = e.ctx
    des, imp, cmd = Desired(), Impedance(), Command()
    gen.step(ctx, des)
    q, dq = s.state.q.copy(), s.state.dq.copy()

    def compute():
        m._key = None  # force the evaluation the memo would skip
        m.compute(q, dq)

    def dynamics():
        m._dyn_seq = -1
        m.dynamics()

    def impedance():
        ctrl.impedance(ctx, des, imp)
        e.safety.limit_stiffness(imp)
        ctrl.damping(ctx, imp)
        e.safety.limit_damping(imp)

    impedance()
    tau = np.zeros(7)
    out = {
        "physics (mj_step x2)": cpu_us(lambda: mujoco.mj_step(b.m, b.d, nstep=2), repeat=repeat),
        "model: pinocchio + outputs": cpu_us(compute, repeat=repeat),
        "model: Lambda, M^-1 J^T, J̇q̇": cpu_us(dynamics, repeat=repeat),
        "momentum observer (model cached)": cpu_us(lambda: b.observer.update(q, dq, s.state.tau_J), repeat=repeat),
        "measurement (observer, model cached)": cpu_us(b._measure, repeat=repeat),
        "generator: min-jerk pose": cpu_us(lambda: gen.step(ctx, des), repeat=repeat),
        "impedance, bounds, damping (diagonal K)": cpu_us(impedance, repeat=repeat),
        "Cartesian law": cpu_us(lambda: ctrl.torque(ctx, des, imp, cmd), repeat=repeat),
        "torque filter": cpu_us(lambda: e.safety.filter_torque(tau, q, dq), repeat=repeat),
        "State record (telemetry)": cpu_us(lambda: e.telemetry.record(e.record, s.state, m, des, imp, cmd, e.tau,
                                                                      e.safety.counts), repeat=repeat),
    }
    for widths in ([32, 16], [256, 128, 64]):
        from vilc.server.skills.control.learned import MLP

        mlp = MLP(model_request(widths).learned_impedance.model)
        out[f"learned model {'x'.join(map(str, widths))}: features + forward"] = cpu_us(
            lambda mlp=mlp: mlp(mlp.features_of(m.O_T_EE, m.twist, s.state.O_F_ext_hat_K)), repeat=repeat)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m vilc.tools.kernel_bench", description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=15)
    p.add_argument("--json", help="also write the figures here")
    args = p.parse_args(argv)
    res = {mode: {"parts": parts(mode, args.repeat), "ticks": whole_ticks(mode, args.repeat)}
           for mode in ("reference", "compiled")}
    print(f"{'part [µs CPU per call, min of ' + str(args.repeat) + ']':48s} {'reference':>10s} {'compiled':>10s}")
    for k in res["reference"]["parts"]:
        print(f"{k:48s} {res['reference']['parts'][k]:10.1f} {res['compiled']['parts'][k]:10.1f}")
    print(f"\n{'whole tick: read + tick = total [µs CPU]':48s} {'reference':>22s} {'compiled':>22s}")
    for k, r in res["reference"]["ticks"].items():
        c = res["compiled"]["ticks"][k]
        print(f"{k:48s} {r['read']:6.1f} +{r['tick']:6.1f} ={r['total']:6.1f} {c['read']:6.1f} +{c['tick']:6.1f} "
              f"={c['total']:6.1f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
