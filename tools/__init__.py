"""vilc.tools — the ``vilc`` command: first move, the Duplo pipeline, recording, benchmarks, plots.

Tools drive a server only through :mod:`vilc.client`, like any user; the embedded default starts
its own ``vilc-server`` process on a free loopback port (:mod:`.embedded`).
"""
