"""vilc.server — the Control-PC daemon: runs skills at 1 kHz against a robot backend.

Imports never reach :mod:`vilc.client` or torch; the server speaks to clients only through
:mod:`vilc.protocol` over Zenoh.
"""
