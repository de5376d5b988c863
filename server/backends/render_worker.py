"""Pictures of the simulated scene, drawn in a worker process.

MuJoCo's Python bindings hold the GIL while they create an OpenGL context and upload the scene
(about 0.4 s, measured: a 1 ms ticker thread stalled 0.2 s at a time) and while they draw and read
the pixels back (5–10 ms); the PNG encoding holds it too. In the server's process that stalls the
1 kHz loop however the work is split across threads, so all of it runs here, in a process of its own
that keeps its context between pictures. The server sends the joint positions (a copy the loop makes
between two ticks, a few microseconds) and gets PNG bytes back.

Protocol on the worker's stdin/stdout (pickled; a private pipe between two vilc processes): first the
compiled model (MJB bytes), then per picture a request ``(width, height, camera, qpos, mocap_pos,
mocap_quat)`` answered by ``("ok", png)`` or ``("error", reason)``; ``None`` or end of input ends the
worker (so it goes with the server, even one that was killed).
"""

from __future__ import annotations

import io
import os
import pickle
import subprocess
import sys
import tempfile
import threading
from typing import IO, Any

import numpy as np

#: renderers (GL framebuffers) the worker keeps, one per picture size, least recently used closed first
MAX_RENDERERS = 2
#: a picture that takes longer than this is given up and the worker restarted [s]
RENDER_TIMEOUT_S = 60.0


class RenderError(RuntimeError):
    """The worker could not draw the picture (no GL here, an unknown camera, a size over the buffer)."""


class RenderWorker:
    """A lazily started worker process for one compiled model; :meth:`render` is thread-safe."""

    def __init__(self, model: Any) -> None:
        """``model``: the simulation's MjModel, sent to the worker compiled (mjb)."""
        import mujoco

        buf = np.zeros(mujoco.mj_sizeModel(model), dtype=np.uint8)
        mujoco.mj_saveModel(model, None, buf)
        self._mjb = buf.tobytes()
        self._proc: subprocess.Popen[bytes] | None = None
        self._lock = threading.Lock()

    def _start(self) -> tuple[subprocess.Popen[bytes], IO[bytes], IO[bytes]]:
        """The worker (started now if it is not running), its stdin and its stdout."""
        if self._proc is None or self._proc.poll() is not None:
            env = dict(os.environ)
            env.setdefault("MUJOCO_GL", "egl")
            env.setdefault("LP_NUM_THREADS", "1")  # Mesa's software rasteriser: one thread, not one per core
            self._proc = subprocess.Popen([sys.executable, "-m", "vilc.server.backends.render_worker"],
                                          stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
            assert self._proc.stdin is not None  # both are pipes (PIPE above)
            pickle.dump(self._mjb, self._proc.stdin)
        proc = self._proc
        assert proc.stdin is not None and proc.stdout is not None
        return proc, proc.stdin, proc.stdout

    def render(self, width: int, height: int, camera: str, qpos: np.ndarray, mocap_pos: np.ndarray,
               mocap_quat: np.ndarray) -> bytes:
        """A PNG of the scene at ``qpos``; raises RenderError with the worker's reason."""
        with self._lock:
            proc, stdin, stdout = self._start()
            watchdog = threading.Timer(RENDER_TIMEOUT_S, proc.kill)  # a hung worker: EOF below, then a new one
            watchdog.start()
            try:
                pickle.dump((width, height, camera, qpos, mocap_pos, mocap_quat), stdin)
                stdin.flush()
                status, value = pickle.load(stdout)  # blocks in read(): the GIL is free meanwhile
            except (OSError, EOFError, pickle.UnpicklingError) as exc:
                proc.kill()
                proc.wait()
                raise RenderError(f"the render worker died or took over {RENDER_TIMEOUT_S:g} s "
                                  f"({type(exc).__name__}: {exc})") from None
            finally:
                watchdog.cancel()
        if status != "ok":
            raise RenderError(value)
        png: bytes = value
        return png

    def close(self) -> None:
        """Stop the worker process (end of input, then a kill after 5 s)."""
        with self._lock:
            proc, self._proc = self._proc, None
            if proc is not None and proc.poll() is None and proc.stdin is not None:
                try:
                    pickle.dump(None, proc.stdin)
                    proc.stdin.close()
                    proc.wait(5.0)
                except (OSError, subprocess.TimeoutExpired):
                    proc.kill()
                    proc.wait()


def _png(image: np.ndarray) -> bytes:
    from matplotlib import image as mpimg

    buf = io.BytesIO()
    mpimg.imsave(buf, image, format="png")
    return buf.getvalue()


def serve(inp: IO[bytes], out: IO[bytes]) -> None:
    """The worker's loop: read the model from ``inp``, then answer each pickled request with a PNG or an error on ``out``."""
    import mujoco

    with tempfile.TemporaryDirectory(prefix="vilc-render-") as tmp:  # gone once loaded
        path = os.path.join(tmp, "scene.mjb")
        with open(path, "wb") as f:
            f.write(pickle.load(inp))
        m = mujoco.MjModel.from_binary_path(path)
    d = mujoco.MjData(m)
    cams = [m.camera(i).name for i in range(m.ncam)]
    renderers: dict[tuple[int, int], mujoco.Renderer] = {}
    while True:
        try:
            req = pickle.load(inp)
        except EOFError:
            break
        if req is None:
            break
        width, height, camera, qpos, mocap_pos, mocap_quat = req
        try:
            if camera and camera not in cams:
                raise RenderError(f"no camera {camera!r}; cameras: {', '.join(cams)} (or empty: free view)")
            d.qpos[:] = qpos
            if m.nmocap:
                d.mocap_pos[:] = mocap_pos
                d.mocap_quat[:] = mocap_quat
            mujoco.mj_forward(m, d)
            key = (width, height)
            r = renderers.pop(key, None)
            if r is None:
                try:
                    r = mujoco.Renderer(m, height, width)
                except Exception as exc:  # no GL context on this machine, or a size over the buffer
                    raise RenderError(f"offscreen rendering is not available here ({exc}); "
                                      "set MUJOCO_GL=egl (or osmesa with Debian's libosmesa6)") from None
            renderers[key] = r
            while len(renderers) > MAX_RENDERERS:
                renderers.pop(next(iter(renderers))).close()
            r.update_scene(d, camera=camera if camera else -1)
            reply: tuple[str, bytes | str] = ("ok", _png(r.render()))
        except RenderError as exc:
            reply = ("error", str(exc))
        except Exception as exc:  # the server must get an answer whatever went wrong
            reply = ("error", f"rendering failed: {type(exc).__name__}: {exc}")
        pickle.dump(reply, out)
        out.flush()
    for r in renderers.values():
        r.close()


if __name__ == "__main__":
    try:  # a picture may wait; the loop's core may not
        os.nice(19)
    except OSError:
        pass
    # the protocol owns the original stdout; anything a library prints goes to stderr instead
    proto_out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    serve(sys.stdin.buffer, proto_out)
