"""Backends by name: ``--backend NAME`` (``backend = "NAME"``) builds the backend registered under it.

A new robot is a :class:`~vilc.server.backends.base.Backend` (a simulator: a
:class:`~vilc.server.backends.base.SimulatorBackend`) and one ``@register_backend("name")`` factory;
an extension module registers its own and is loaded with ``vilc-server --plugin MODULE``.
Factories import their backend when called, so a server never imports MuJoCo or libfranka it does
not use.
"""

from __future__ import annotations

from collections.abc import Callable

from vilc.server.backends.base import Backend
from vilc.server.config import ServerConfig
from vilc.server.description import RobotDescription
from vilc.server.errors import ConfigError

BackendFactory = Callable[[RobotDescription, ServerConfig], Backend]
_FACTORIES: dict[str, BackendFactory] = {}


def register_backend(name: str) -> Callable[[BackendFactory], BackendFactory]:
    """Decorator: ``factory(desc, config) -> Backend`` builds the backend ``name``."""

    def add(factory: BackendFactory) -> BackendFactory:
        if name in _FACTORIES:
            raise ValueError(f"a backend named {name!r} is registered already")
        _FACTORIES[name] = factory
        return factory

    return add


def backend_names() -> tuple[str, ...]:
    """The registered backends, built-in first."""
    return tuple(_FACTORIES)


def make_backend(desc: RobotDescription, config: ServerConfig) -> Backend:
    """The backend ``config.backend`` for the robot ``desc``; ConfigError naming the valid ones."""
    factory = _FACTORIES.get(config.backend)
    if factory is None:
        raise ConfigError(f"backend: {config.backend!r} is not one of {', '.join(_FACTORIES)}")
    return factory(desc, config)


@register_backend("mujoco")
def _mujoco(desc: RobotDescription, config: ServerConfig) -> Backend:
    from vilc.server.backends.mujoco import MujocoBackend

    add_objects = None
    if config.mujoco.scene == "duplo":
        from vilc.server.backends.duplo import add_duplo

        add_objects = add_duplo
    return MujocoBackend(desc, config, add_objects)


@register_backend("libfranka")
def _libfranka(desc: RobotDescription, config: ServerConfig) -> Backend:
    from vilc.server.backends.libfranka import make_libfranka_backend

    return make_libfranka_backend(desc, config)
