"""``vilc view``: the arm live in a web page — its pose, its stiffness ellipsoid, the external force,
plots, the skill and the loop — and, with ``--control``, an operator's controls; ``vilc view run.mcap``
plays a recording on the same page.

    vilc view --connect tcp/127.0.0.1:7447 --port 8080        # prints http://127.0.0.1:8080
    vilc view --connect tcp/127.0.0.1:7447 --control          # holds the commander lease while a page is open
    vilc view run.mcap                                         # timeline, pause, speed

Why viser and not rerun's web viewer
------------------------------------
Both draw 3D scenes and time series in a browser from Python. **rerun** (``rerun-sdk``) logs timestamped
entities into its own viewer (a Rust/WebAssembly application, served by ``rr.serve_web()`` or
embedded): it shines at recording and scrubbing large multimodal logs, its timeline is built in, and
URDFs load through its data loaders. But it is a viewer, not an application: it has no widgets that
call back into Python (no sliders, buttons or draggable gizmos; its blueprint API arranges views, it does
not take input), so ``--control`` would need a second web page beside it; and its wheel is large (a
native viewer included) with a fast-moving API. **viser** serves a small React/three.js client from its
own wheel, draws URDFs through ``yourdfpy`` (:class:`viser.extras.ViserUrdf`, the same example-robot-data
URDF and meshes as the server), and its GUI elements — sliders, buttons, transform controls, uPlot
charts, Markdown — call back into the Python process that owns the robot connection. One process, one
page, read-only or operator, live or replayed: viser. What rerun does better (its own recording format
and timeline) vilc already has in MCAP, which Foxglove opens.

The page is served on loopback unless ``--host`` says otherwise; the viewer reaches the server like any
client (a ``vilc-viewer`` certificate over TLS suffices without ``--control``).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("recording", nargs="?", help="an MCAP recording to play back instead of a live server")
    p.add_argument("--connect", default="tcp/127.0.0.1:7447", help="the server's endpoint (default tcp/127.0.0.1:7447)")
    p.add_argument("--robot", default="panda")
    p.add_argument("--host", default="127.0.0.1", help="the page's address (default loopback only)")
    p.add_argument("--port", type=int, default=8080, help="the page's port (default 8080)")
    p.add_argument("--control", action="store_true", help="operator controls: take the commander lease while a page "
                   "is open (gizmo, stiffness sliders, guide / hold / stop / home)")
    p.add_argument("--rate", type=float, default=30.0, help="frames a second (default 30)")
    p.add_argument("--camera", default="cell", choices=["cell", "closeup"], help="the page's first view: the whole "
                   "cell, or close to the Duplo bricks")
    p.add_argument("--tls", help="this workstation's certificate folder (vilc certs), for a server on another machine")
    p.add_argument("--insecure", action="store_true", help="reach a server on another machine without TLS (warned)")


def run(args: argparse.Namespace) -> int:
    import logging

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if args.recording and args.control:
        print("vilc view: --control needs a live server, not a recording", file=sys.stderr)
        return 2
    if args.recording:
        from vilc.tools.view.replay import Replay

        view = Replay(args.recording, args.host, args.port, args.rate, camera=args.camera)
    else:
        from vilc.tools.view.live import LiveView

        view = LiveView(args.connect, args.robot, args.host, args.port, control=args.control, tls=args.tls,
                        insecure=args.insecure, rate_hz=args.rate, camera=args.camera)
    print(view.url, flush=True)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: view.stop())
    try:
        view.run()
    except KeyboardInterrupt:
        pass
    finally:
        view.close()
    return 0
