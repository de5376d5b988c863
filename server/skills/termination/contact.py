"""Ends the skill on contact: the estimated external wrench or torque beyond a threshold on any axis
(0 leaves an axis out). Fires on the very tick the estimate crosses."""

from __future__ import annotations

import numpy as np

from vilc.protocol import common_pb2
from vilc.server.skills.base import Command, Desired, Ending, TerminationHandler, TickContext

AXES = ("fx", "fy", "fz", "mx", "my", "mz")


class Contact(TerminationHandler):
    def __init__(self, wrench: np.ndarray | None, torque: np.ndarray | None) -> None:
        """``wrench``: thresholds on |f|, |m| [N, Nm], shape (6,); ``torque``: on the joints' external
        torques [Nm], shape (7,); None, or 0 on an axis: not watched."""
        self.wrench = None if wrench is None else np.asarray(wrench, float).copy()
        self.torque = None if torque is None else np.asarray(torque, float).copy()
        # (thresholds, axes watched), or None
        self._w = None if self.wrench is None else (self.wrench, self.wrench > 0)
        self._t = None if self.torque is None else (self.torque, self.torque > 0)

    def check(self, ctx: TickContext, desired: Desired, command: Command) -> Ending | None:
        s = ctx.state
        if self._w is not None:
            limit, watched = self._w
            over = watched & (np.abs(s.O_F_ext_hat_K) > limit)
            if over.any():
                i = int(np.argmax(over))
                return Ending(common_pb2.TERMINATION_CONTACT_WRENCH,
                              f"|{AXES[i]}| = {abs(s.O_F_ext_hat_K[i]):.2f} over the threshold {limit[i]:g}")
        if self._t is not None:
            limit, watched = self._t
            over = watched & (np.abs(s.tau_ext_hat) > limit)
            if over.any():
                i = int(np.argmax(over))
                return Ending(common_pb2.TERMINATION_CONTACT_TORQUE,
                              f"|tau_ext_{i + 1}| = {abs(s.tau_ext_hat[i]):.2f} Nm over the threshold {limit[i]:g} Nm")
        return None
