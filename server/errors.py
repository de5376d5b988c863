"""The server's exceptions. They are raised only while setting up or while validating a request at
the edge — never inside the 1 kHz tick, which returns result values instead."""

from __future__ import annotations


class ServerError(Exception):
    """Base of every vilc.server exception."""


class ConfigError(ServerError):
    """A configuration, command-line option or robot description that cannot be used; says what to change."""


class Refusal(ServerError):
    """A client's request or stream message that is refused: the field and the reason go back to the client."""

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason

    def within(self, prefix: str) -> "Refusal":
        """The same refusal with ``prefix.`` in front of its field name."""
        return Refusal(f"{prefix}.{self.field}" if self.field else prefix, self.reason)
