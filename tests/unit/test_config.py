"""Typed configuration: unknown keys and wrong types are refused with their path."""

from __future__ import annotations

import pytest

from vilc.server import config
from vilc.server.errors import ConfigError


def test_defaults_and_overrides():
    c = config.load(overrides=[config.parse_override("mujoco.noise.tau_J_std=0.2"), {"clock": "lockstep"}])
    assert c.mujoco.noise.tau_J_std == 0.2 and c.clock == "lockstep" and c.safety.torque_rate_limit == 1000.0


@pytest.mark.parametrize("override, message", [
    ({"mujoco": {"nosie": {}}}, "mujoco.nosie: unknown key; valid keys here: timestep"),
    ({"clock": "fast"}, "clock: 'fast' is not one of realtime, lockstep"),
    ({"tick_s": "1ms"}, "tick_s: expected a number"),
    ({"safety": {"stiffness_translational": [10, 1]}}, "need 0 <= lower <= upper"),
    ({"listen": "tcp/0.0.0.0:7447"}, "not a loopback endpoint"),
    ({"backend": "libfranka"}, "libfranka.robot_ip: the libfranka backend needs --robot-ip"),
    ({"mujoco": {"timestep": 0.0003}}, "must divide tick_s"),
    ({"safety": {"max_offset_speed": 0.0}}, "safety.max_offset_speed: 0.0 must be > 0"),
])
def test_bad_config_is_refused_with_its_path(override, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace("[", r"\[")):
        config.load(overrides=[override])


def test_config_file(tmp_path):
    p = tmp_path / "server.toml"
    p.write_text('clock = "lockstep"\n[mujoco]\nseed = 3\n')
    assert config.load(p).mujoco.seed == 3
    p.write_text("clock = \n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        config.load(p)
