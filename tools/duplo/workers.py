"""Where the Duplo experiment's episodes run: here, on the one server this process drives
(``Here``), or on N simulator servers at once, each driven by its own worker process (``Pool``).

Every episode starts with a seeded ``Sim.reset`` and counts its time in ticks, so its numbers do not
depend on which server ran it or what that server ran before: N workers give the results of one, bit
for bit (tests/integration/test_duplo.py checks it).
"""

from __future__ import annotations

import atexit
import multiprocessing
import os
import threading
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from vilc.client import Arm, Refused, Sim
from vilc.client.errors import VilcError
from vilc.tools.duplo import online
from vilc.tools.duplo import pipeline as P

#: ticks per step while a blocking call waits for a skill to end: each step is a query and its reply
#: (measured: 100 instead of 25 cuts the CPU per simulated second by a fifth, joint impedance, empty
#: scene; the skill's end is seen up to 99 ticks late, which is the same on every run)
CHUNK = 100


def default_workers() -> int:
    """The cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def picture(sim: Sim, path: Path, camera: str) -> str:
    """The picture's file name, or why there is none (a refusal, or a renderer too slow to start)."""
    try:
        path.write_bytes(sim.render(1024, 768, camera))
        return path.name
    except Refused as exc:
        return f"(no picture: {exc.reason})"
    except VilcError as exc:  # the renderer's start on a loaded machine can outlast the query's timeout
        return f"(no picture: {exc})"


def read_task(arm: Arm, sim: Sim, seed: int) -> P.Task:
    sim.reset(seed=P.episode_seed("teach", seed))  # the task is read at one tick, whatever ran before
    try:
        return P.Task.from_sim(arm, sim)
    except Refused as exc:
        raise SystemExit(f"the server has no Duplo scene ({exc.reason}); start it with --scene duplo") from None


class Here:
    """The episodes one after another on the server ``arm`` and ``sim`` talk to, stepped by ``clock``."""

    workers = 1

    def __init__(self, arm: Arm, sim: Sim, clock, seed: int) -> None:
        self.arm, self.sim, self.clock = arm, sim, clock
        self.task = read_task(arm, sim, seed)
        self.server = {"backend": arm.info.backend, "clock": arm.info.clock, "version": arm.info.version}

    def pictures(self, folder: Path, seed: int) -> dict[str, str]:
        read_task(self.arm, self.sim, seed)  # the scene as the task was read, whatever ran before
        return {"scene": picture(self.sim, folder / "scene.png", "front"),
                "closeup": picture(self.sim, folder / "closeup.png", "duplo")}

    def demos(self, jobs: Iterable[tuple[int, int]], folder: Path, done: Callable[[], None]) -> list:
        out = []
        for index, seed in jobs:
            out.append(P.teach_and_execute(self.arm, self.sim, self.clock, self.task, index, seed, folder))
            done()
        return out

    def online(self, seed: int, starts: list[int], net, proto, done: Callable[[], None]) -> list:
        out = []
        for run, start_seed in enumerate(starts):
            out.append(online.run_start(self.arm, self.sim, self.task, seed, run, start_seed, net, proto))
            done()
        return out

    def close(self) -> None:
        pass


# ---------------------------------------------------------------------- worker processes
_worker: dict = {}


def _init(seed: int, log_dir: str) -> None:
    """In a worker: its own lockstep simulator with the Duplo scene, held from here on."""
    import torch

    from vilc.tools.embedded import EmbeddedServer

    torch.set_num_threads(1)  # one core per worker; and the client mode's predictions alike in every worker
    log = Path(log_dir) / f"server-{os.getpid()}.log"
    # a long step lease: the simulator stays held (and idle, at no CPU) while the main process trains
    # (a first start compiles the tick's kernels into their cache: minutes on a loaded machine)
    server = EmbeddedServer(clock="lockstep", scene="duplo", seed=seed, log_path=log,
                            extra=["--set", "step_lease_s=3600"], startup_timeout=300.0)
    arm, sim = Arm("panda", connect=server.endpoint), Sim("panda", connect=server.endpoint)
    ctx = sim.lockstep(arm, chunk=CHUNK)
    clock = ctx.__enter__()
    _worker.update(server=server, arm=arm, sim=sim, ctx=ctx, here=Here(arm, sim, clock, seed))
    atexit.register(_close)
    threading.Thread(target=_watch_parent, args=(os.getppid(),), name="vilc-duplo-parent", daemon=True).start()


def _watch_parent(parent: int) -> None:
    """A worker whose main process is gone (killed: no pool shutdown, no atexit there) stops its server."""
    while os.getppid() == parent:
        time.sleep(1.0)
    _close()
    os._exit(1)


def _close() -> None:
    """At the worker's exit: its server stopped (by its PID); the sessions may be closed already."""
    if "server" not in _worker:
        return
    for fn in (lambda: _worker["ctx"].__exit__(None, None, None), _worker["arm"].close, _worker["sim"].close):
        try:
            fn()
        except Exception:  # noqa: BLE001 - the server is stopped below whatever the sessions say
            pass
    _worker.pop("server").stop()


def _task() -> tuple[P.Task, dict]:
    return _worker["here"].task, _worker["here"].server


def _pictures(folder: str, seed: int) -> dict[str, str]:
    return _worker["here"].pictures(Path(folder), seed)


def _demo(index: int, seed: int, folder: str):
    here = _worker["here"]
    return P.teach_and_execute(here.arm, here.sim, here.clock, here.task, index, seed, Path(folder))


def _online(seed: int, run: int, start_seed: int, net, proto_bytes: bytes):
    from vilc.protocol import model_pb2

    here = _worker["here"]
    proto = model_pb2.ImpedanceModel.FromString(proto_bytes)
    return online.run_start(here.arm, here.sim, here.task, seed, run, start_seed, net, proto)


class Pool:
    """``n`` worker processes, each with its own lockstep simulator (started here, stopped on close)."""

    def __init__(self, n: int, seed: int, log_dir: Path) -> None:
        self.workers = n
        self._ex = ProcessPoolExecutor(n, mp_context=multiprocessing.get_context("spawn"), initializer=_init,
                                       initargs=(seed, str(log_dir)))
        # as many tasks as workers at once: every worker starts (and its simulator) now, not on demand
        first = [self._ex.submit(_task) for _ in range(n)]
        self.task, self.server = first[0].result()
        for f in first[1:]:
            f.result()

    def _map(self, fn, args: list[tuple], done: Callable[[], None]) -> list:
        futures = [self._ex.submit(fn, *a) for a in args]
        for f in futures:
            f.add_done_callback(lambda _f: done())
        return [f.result() for f in futures]  # in submission order, whoever ran them

    def pictures(self, folder: Path, seed: int) -> dict[str, str]:
        return self._ex.submit(_pictures, str(folder), seed).result()

    def demos(self, jobs: Iterable[tuple[int, int]], folder: Path, done: Callable[[], None]) -> list:
        return self._map(_demo, [(i, s, str(folder)) for i, s in jobs], done)

    def online(self, seed: int, starts: list[int], net, proto, done: Callable[[], None]) -> list:
        blob = proto.SerializeToString()
        return self._map(_online, [(seed, run, s, net, blob) for run, s in enumerate(starts)], done)

    def close(self) -> None:
        self._ex.shutdown(wait=True, cancel_futures=True)
