"""The one registry of skill parts: every trajectory generator, feedback controller and termination
handler a ``SkillRequest`` can name.

An entry declares the part's proto message, the spaces it gives or follows, and the builder that
turns a message into a part (validating it, raising :class:`~vilc.server.errors.Refusal`). What a
built part does each tick it declares itself: ``stream_fields``, ``caps``
(:class:`~vilc.server.skills.base.Capabilities`), a controller's ``hold``. Built-in parts are named
by their ``oneof`` member of ``skill.proto``; an extension by its own message's full name, sent
packed in the ``custom_trajectory`` / ``custom_controller`` / ``Termination.custom`` ``Any``::

    from vilc.server.skills.registry import BuildContext, register

    @register("controller", my_pb2.MySpring, spaces={Space.JOINT})
    def _build(m: my_pb2.MySpring, ctx: BuildContext) -> FeedbackController:
        return MySpring(...)

The server imports extension modules named with ``--plugin``; see ``docs/adding_a_controller.md``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Literal

from google.protobuf import any_pb2
from google.protobuf.message import DecodeError, Message

from vilc.server.config import ServerConfig
from vilc.server.description import RobotDescription
from vilc.server.errors import ConfigError, Refusal
from vilc.server.skills.base import Space

Kind = Literal["trajectory", "controller", "termination"]
KINDS: tuple[Kind, ...] = ("trajectory", "controller", "termination")
#: the ``Any`` member that carries an extension's message, per kind of part
CUSTOM_FIELD: dict[Kind, str] = {"trajectory": "custom_trajectory", "controller": "custom_controller",
                                 "termination": "custom"}
BOTH_SPACES = frozenset({Space.JOINT, Space.CARTESIAN})


@dataclass
class BuildContext:
    """What a builder may read: the robot's description and the server's configuration."""

    desc: RobotDescription
    config: ServerConfig


@dataclass(frozen=True)
class PartType:
    """One registered kind of part."""

    kind: Kind
    #: the ``oneof`` member (built-in) or the message's full name (an extension)
    name: str
    message: type[Message]
    #: ``build(message, ctx)`` → the part; raises Refusal naming the field under the message
    build: Callable[[Any, BuildContext], Any]
    #: a generator: the spaces of the targets it can give (both: it settles with the controller);
    #: a controller: the spaces of the targets it follows; a termination: unused
    spaces: frozenset[Space] = BOTH_SPACES
    builtin: bool = False


class Registry:
    """Part types by kind and name; :data:`REGISTRY` is the server's."""

    def __init__(self) -> None:
        self._parts: dict[Kind, dict[str, PartType]] = {k: {} for k in KINDS}

    def add(self, part: PartType) -> PartType:
        """Register ``part``; a second part of the same kind and name is an error (not a silent swap)."""
        if part.kind not in self._parts:
            raise ValueError(f"kind {part.kind!r} is not one of {', '.join(KINDS)}")
        table = self._parts[part.kind]
        if part.name in table:
            raise ValueError(f"a {part.kind} named {part.name!r} is registered already")
        table[part.name] = part
        return part

    def remove(self, kind: Kind, name: str) -> None:
        """Unregister (tests that register a part of their own undo it)."""
        self._parts[kind].pop(name, None)

    def names(self, kind: Kind, spaces: Iterable[Space] | None = None) -> list[str]:
        """The names a request may use for ``kind``, built-in first; with ``spaces``, only the
        generators that can give targets in one of them."""
        wanted = None if spaces is None else frozenset(spaces)
        return [p.name for p in self._parts[kind].values() if wanted is None or p.spaces & wanted]

    def resolve(self, kind: Kind, holder: Message, member: str | None, field: str,
                unset: str = "") -> tuple[PartType, Message, str]:
        """The part type and message of ``holder``'s oneof member ``member`` (an extension's ``Any``
        unpacked), and the field path its refusals go under (``field.member``). Raises Refusal for an
        unset member (naming ``unset``) or an unregistered extension, listing the valid ones."""
        table = self._parts[kind]
        if member is None:
            raise Refusal(unset or field, f"is not set; set one of: {', '.join(self.names(kind))}")
        if member != CUSTOM_FIELD[kind]:
            part = table.get(member)
            if part is None:  # a oneof member without a builder
                raise Refusal(f"{field}.{member}", f"is not supported; valid: {', '.join(self.names(kind))}")
            return part, getattr(holder, member), f"{field}.{member}"
        packed: any_pb2.Any = getattr(holder, member)
        where = f"{field}.{member}"
        name = packed.TypeName()
        part = table.get(name)
        if part is None or part.builtin:
            extensions = [p.name for p in table.values() if not p.builtin]
            raise Refusal(f"{where}.type_url", f"{packed.type_url!r} names no registered {kind} extension; "
                                               f"registered: {', '.join(extensions) or 'none'}")
        msg = part.message()
        try:
            ok = packed.Unpack(msg)
        except DecodeError as exc:
            raise Refusal(f"{where}.value", f"is not a valid {name}: {exc}") from None
        if not ok:  # pragma: no cover - the type name was matched above
            raise Refusal(f"{where}.type_url", f"does not name {name}")
        return part, msg, where


REGISTRY = Registry()


def register(kind: Kind, message: type[Message], *, name: str | None = None,
             spaces: Iterable[Space] = BOTH_SPACES, registry: Registry | None = None,
             builtin: bool = False) -> Callable[[Callable[[Any, BuildContext], Any]], Callable[[Any, BuildContext], Any]]:
    """Decorator: register ``build`` as the builder of ``message`` parts of ``kind``. An extension
    (the default) is named by the message's full name; a built-in by its ``oneof`` member ``name``."""

    def add(build: Callable[[Any, BuildContext], Any]) -> Callable[[Any, BuildContext], Any]:
        part_name = name if name is not None else message.DESCRIPTOR.full_name
        (registry or REGISTRY).add(PartType(kind, part_name, message, build, frozenset(spaces), builtin))
        return build

    return add


def load_plugins(modules: Iterable[str]) -> None:
    """Import each extension module (``vilc-server --plugin MODULE``); importing registers its parts."""
    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError as exc:
            raise ConfigError(f"--plugin {name}: cannot import it ({exc}); give an importable module name, "
                              "e.g. mypackage.my_controller") from None
