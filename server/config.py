"""The server's configuration: typed dataclasses, built from a TOML/JSON file, command-line flags and
``--set section.key=value`` overrides. Unknown keys and values of the wrong type are refused with the
key's path and the valid choices."""

from __future__ import annotations

import dataclasses
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

from vilc.protocol import keys as keys_mod
from vilc.protocol import session as session_mod
from vilc.server.errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10 (Ubuntu 22.04): the same parser, from PyPI
    import tomli as tomllib

CLOCKS = ("realtime", "lockstep")
SCENES = ("table", "duplo")
ROBOT_MODELS = ("panda", "fr3")
REALTIME = ("ignore", "enforce")  # libfranka.realtime
GATE_MODES = ("clip", "refuse")  # stream_gate.mode
KERNELS = ("compiled", "reference")  # the tick's numeric path (vilc.server.kernels)


@dataclass
class SafetyConfig:
    """Applied on every tick whatever the skill (SPEC §5 for the torque limits)."""

    torque_rate_limit: float = 1000.0  # [Nm/s]
    joint_position_margin: float = 0.05  # [rad] soft zone inside each hard joint limit
    joint_position_stiffness: float = 200.0  # [Nm/rad] push-back inside the soft zone
    joint_velocity_fraction: float = 0.9  # soft velocity limit as a fraction of the joint's max
    joint_velocity_damping: float = 5.0  # [Nms/rad] added beyond the soft velocity limit
    stiffness_translational: tuple[float, float] = (0.0, 3000.0)  # [N/m]
    stiffness_rotational: tuple[float, float] = (0.0, 300.0)  # [Nm/rad]
    damping_translational: tuple[float, float] = (0.0, 600.0)  # [Ns/m]
    damping_rotational: tuple[float, float] = (0.0, 60.0)  # [Nms/rad]
    stiffness_rate_alpha: float = 20.0  # [1/s] Theorem 1's alpha; 0 turns the rise-rate limit off
    # the Cartesian law's pose error is clipped to these norms, so a far target pulls with at most
    # K times them rather than at the torque clamp [m], [rad]
    max_position_error: float = 0.1
    max_rotation_error: float = 0.5
    #: a pose offset (streamed into a variable-impedance skill, or a policy's) moves the target at most
    #: this fast [m/s]
    max_offset_speed: float = 0.1


@dataclass
class StreamGateConfig:
    """Checks on each streamed pose, on the network thread (franka-node's and franky's target gate)."""

    max_jump_m: float = 0.05  # [m] from the previous target of the same skill
    max_jump_rad: float = 0.3  # [rad]
    max_lead_m: float = 0.10  # [m] from the measured pose
    max_lead_rad: float = 0.5  # [rad]
    mode: str = "clip"  # "clip": move the target onto the limit (counted); "refuse": drop it (counted)


@dataclass
class NoiseConfig:
    """Sensor noise of the simulated arm (Gaussian, seeded)."""

    tau_J_std: float = 0.05  # [Nm] joint torque sensors
    q_std: float = 0.0  # [rad]
    dq_std: float = 0.0  # [rad/s]


@dataclass
class MujocoConfig:
    timestep: float = 0.0005  # [s] physics step; the 1 ms tick runs tick_s / timestep sub-steps
    scene: str = "table"  # "table" or "duplo" (the brick-insertion experiment)
    seed: int = 0  # noise and mismatch
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    inertia_mismatch: float = 0.0  # relative std of the simulated link masses/inertias vs the model
    observer_gain: float = 150.0  # [1/s] momentum observer of the external torque (as on the Panda)
    gripper_width: float = 0.08  # [m] initial opening
    home: tuple[float, ...] = ()  # initial joints [rad]; empty: the description's home


LEASE_ON_LOSS = ("hold", "finish")


@dataclass
class LeaseConfig:
    """The commander lease (server/lease.py): what happens when the commanding client goes away."""

    on_loss: str = "hold"  # "hold": end the running skill now, hold the arm; "finish": let it end on its own
    token_grace_s: float = 1.0  # [s] a commander whose liveliness token has not shown up by then loses the lease


@dataclass
class LibfrankaConfig:
    robot_ip: str = ""
    realtime: str = "ignore"  # "enforce" needs a real-time kernel; "ignore" runs on any Linux
    collision_torque: tuple[float, float] = (20.0, 40.0)  # [Nm] lower/upper contact/collision thresholds (all joints)
    collision_force: tuple[float, float] = (20.0, 40.0)  # [N] Cartesian thresholds
    load_mass: float = 0.0  # [kg] payload set on the robot


@dataclass
class NetworkConfig:
    """The server on a network (docs/two_machines.md). ``router``: the server's own Zenoh session is a
    router, for workstations that connect in client mode; ``listen``: its network endpoints besides the
    loopback ``listen`` above (e.g. ``tls/10.0.0.1:7447``); ``tls_dir``: its certificate folder (``vilc
    certs``), which turns on mutual TLS and the role-based access control; ``insecure``: allow a network
    endpoint without TLS (logged as a warning); ``link_lease_ms``: Zenoh's link lease in router mode."""

    router: bool = False
    listen: tuple[str, ...] = ()
    tls_dir: str = ""
    insecure: bool = False
    link_lease_ms: int = 1000  # [ms] a silent workstation or cut link is noticed this long after its last message


@dataclass
class ServerConfig:
    robot: str = "panda"  # name in the keys vilc/<robot>/...
    robot_model: str = "panda"
    backend: str = "mujoco"
    clock: str = "realtime"
    listen: str = keys_mod.DEFAULT_ENDPOINT
    tick_s: float = 0.001
    history_s: float = 30.0  # telemetry kept for history queries [s]
    # The realtime clock sleeps until shortly before each slot, then spins (yielding) to it. On a VM whose
    # vCPU idles, a wake-up takes hundreds of us even under SCHED_FIFO (a 250 us spin: the empty loop's
    # period p99 1245 us, quiet), and the first tick after it runs slower (cold core): a long spin. But the
    # loop must leave its core idle for part of each period: a SCHED_FIFO thread that holds a core for more
    # than 95 % of a second is stopped by Linux (6.12+: its fair server) for up to 50 ms (once 530 ms), to
    # run the ordinary threads it starved. Bare clock, 100 us tick, 900 us spin, 8 s: 380 slots lost with
    # no sleep, none with a 50 us sleep each period; with both cores busy 879, 60 and, with 100 us, 20.
    spin_us: float = 900.0  # the longest spin before each slot [us]
    min_sleep_us: float = 100.0  # the shortest sleep in each period, however long the tick took [us]
    max_catch_up_ms: float = 100.0  # realtime clock: held up this long or less, run the lost slots back to back [ms]
    loop_rt_priority: int = 80  # realtime clock: the loop thread's SCHED_FIFO priority, 0 = none (needs CAP_SYS_NICE; else loop_nice)
    loop_nice: int = -10  # scheduling priority of the loop thread without SCHED_FIFO (negative needs CAP_SYS_NICE; skipped if denied)
    gil_switch_us: float = 200.0  # Python's GIL switch interval: how long another thread may hold up the tick [us]
    step_lease_s: float = 2.0  # lockstep: a stepping client that is silent this long is let go [s]
    joint_stiffness: tuple[float, ...] = (600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0)  # idle hold [Nm/rad]
    nullspace_stiffness: float = 10.0  # [Nm/rad] default posture stiffness of Cartesian controllers
    kernels: str = "compiled"  # the tick's numbers: "compiled" (numba kernels) or "reference" (numpy)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    stream_gate: StreamGateConfig = field(default_factory=StreamGateConfig)
    mujoco: MujocoConfig = field(default_factory=MujocoConfig)
    libfranka: LibfrankaConfig = field(default_factory=LibfrankaConfig)
    lease: LeaseConfig = field(default_factory=LeaseConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)

    def validate(self) -> "ServerConfig":
        """This configuration, every value checked (ConfigError naming the key and what would be valid)."""
        from vilc.server.backends.registry import backend_names  # it imports this module

        _choice("backend", self.backend, backend_names())
        _choice("clock", self.clock, CLOCKS)
        _choice("kernels", self.kernels, KERNELS)
        _choice("robot_model", self.robot_model, ROBOT_MODELS)
        _choice("mujoco.scene", self.mujoco.scene, SCENES)
        _choice("lease.on_loss", self.lease.on_loss, LEASE_ON_LOSS)
        if not (0.05 <= self.lease.token_grace_s <= 30.0):
            raise ConfigError(f"lease.token_grace_s: {self.lease.token_grace_s} is outside [0.05, 30] s")
        self._validate_network()
        if not (0 <= self.loop_rt_priority <= 99):
            raise ConfigError(f"loop_rt_priority: {self.loop_rt_priority} is outside [0, 99] (SCHED_FIFO's range; 0 = none)")
        if not (0.0 <= self.spin_us <= self.tick_s * 1e6):
            raise ConfigError(f"spin_us: {self.spin_us} us is outside [0, tick_s] = [0, {self.tick_s * 1e6:g}] us")
        if not (0.0 <= self.min_sleep_us <= self.tick_s * 1e6):
            raise ConfigError(f"min_sleep_us: {self.min_sleep_us} us is outside [0, tick_s] = [0, {self.tick_s * 1e6:g}] us")
        if not (0.0 <= self.max_catch_up_ms <= 10_000.0):
            raise ConfigError(f"max_catch_up_ms: {self.max_catch_up_ms} is outside [0, 10000] ms (0: skip every lost slot)")
        if not (1e-4 <= self.tick_s <= 0.01):
            raise ConfigError(f"tick_s: {self.tick_s} is outside [0.0001, 0.01] s")
        steps = self.tick_s / self.mujoco.timestep
        if abs(steps - round(steps)) > 1e-9 or round(steps) < 1:
            raise ConfigError(f"mujoco.timestep: {self.mujoco.timestep} s must divide tick_s {self.tick_s} s")
        if self.history_s <= 0 or self.history_s > 600:
            raise ConfigError(f"history_s: {self.history_s} is outside (0, 600] s")
        if self.backend == "libfranka" and not self.libfranka.robot_ip:
            raise ConfigError("libfranka.robot_ip: the libfranka backend needs --robot-ip")
        if self.backend == "libfranka" and self.clock != "realtime":
            raise ConfigError("clock: a real robot runs only in realtime; lockstep is for the simulator")
        if self.backend == "libfranka":
            _choice("libfranka.realtime", self.libfranka.realtime, REALTIME)
            if self.tick_s != 0.001:
                raise ConfigError(f"tick_s: a Franka arm runs at 1 kHz; set tick_s = 0.001 (got {self.tick_s})")
        if self.backend == "mujoco" and self.robot_model != "panda":
            raise ConfigError(f"robot_model: the MuJoCo scene simulates the Panda only; --robot-model {self.robot_model} "
                              "needs --backend libfranka (a simulated FR3: franky-sim, see tests/integration/test_libfranka.py)")
        if not 0 <= self.mujoco.seed <= (1 << 63) - 1:
            raise ConfigError(f"mujoco.seed: {self.mujoco.seed} must be in [0, 2^63)")
        _choice("stream_gate.mode", self.stream_gate.mode, GATE_MODES)
        for key in ("max_jump_m", "max_jump_rad", "max_lead_m", "max_lead_rad"):
            if not getattr(self.stream_gate, key) > 0:
                raise ConfigError(f"stream_gate.{key}: {getattr(self.stream_gate, key)} must be > 0")
        for key in ("max_position_error", "max_rotation_error", "max_offset_speed"):
            if not getattr(self.safety, key) > 0:
                raise ConfigError(f"safety.{key}: {getattr(self.safety, key)} must be > 0")
        if not self.safety.max_rotation_error <= 3.14159:
            raise ConfigError(f"safety.max_rotation_error: {self.safety.max_rotation_error} rad must be <= pi")
        for name in ("stiffness_translational", "stiffness_rotational", "damping_translational", "damping_rotational"):
            lo, hi = getattr(self.safety, name)
            if not (0 <= lo <= hi):
                raise ConfigError(f"safety.{name}: bounds ({lo}, {hi}) need 0 <= lower <= upper")
        return self

    def _validate_network(self) -> None:
        try:  # judged by the address it resolves to, not by its spelling
            local = session_mod.is_loopback(self.listen)
        except ValueError as exc:
            raise ConfigError(f"listen: {exc}") from None
        if not local:
            raise ConfigError(f"listen: {self.listen!r} is not a loopback endpoint; use tcp/127.0.0.1:<port> and put "
                              "network endpoints in network.listen (vilc-server --router --tls-dir DIR --listen tls/ADDR:PORT)")
        net = self.network
        insecure = net.insecure or session_mod.insecure_from_env()  # VILC_ALLOW_REMOTE=1, the old opt-in
        if net.listen and not (net.router or insecure):
            raise ConfigError(f"network.listen: {', '.join(net.listen)} needs --router (with --tls-dir for mutual TLS "
                              "and access control) or --insecure")
        if net.tls_dir:
            try:
                session_mod.TlsFiles.from_dir(net.tls_dir)
            except ValueError as exc:
                raise ConfigError(f"network.tls_dir: {exc}") from None
        for i, e in enumerate(net.listen):
            try:
                session_mod.check_endpoint(e, secured=bool(net.tls_dir), insecure=insecure)
            except ValueError as exc:
                raise ConfigError(f"network.listen[{i}]: {exc}") from None
        if not 100 <= net.link_lease_ms <= 600_000:
            raise ConfigError(f"network.link_lease_ms: {net.link_lease_ms} is outside [100, 600000] ms")

    def to_dict(self) -> dict[str, Any]:
        """The configuration as nested dicts (what ``info`` reports as JSON)."""
        return dataclasses.asdict(self)


def _choice(key: str, value: str, valid: tuple[str, ...]) -> None:
    if value not in valid:
        raise ConfigError(f"{key}: {value!r} is not one of {', '.join(valid)}")


def _convert(path: str, hint: Any, value: Any) -> Any:
    origin = get_origin(hint)
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        if not isinstance(value, dict):
            raise ConfigError(f"{path}: expected a table of keys, got {value!r}")
        return from_dict(hint, value, path)
    if origin is tuple:
        args = get_args(hint)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{path}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(f"{path}[{i}]", args[0], v) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{path}: expected {len(args)} values, got {len(value)}")
        return tuple(_convert(f"{path}[{i}]", a, v) for i, (a, v) in enumerate(zip(args, value)))
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path}: expected a number, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: expected a string, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: expected true or false, got {value!r}")
        return value
    raise ConfigError(f"{path}: unsupported type {hint}")  # pragma: no cover


def from_dict(cls: type, data: dict[str, Any], path: str = "") -> Any:
    """Build dataclass ``cls`` from ``data``; unknown keys are refused with the valid ones listed."""
    hints = get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    kwargs = {}
    for key, value in data.items():
        full = f"{path}.{key}" if path else key
        if key not in hints:
            raise ConfigError(f"{full}: unknown key; valid keys here: {', '.join(names)}")
        kwargs[key] = _convert(full, hints[key], value)
    return cls(**kwargs)


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def parse_override(text: str) -> dict[str, Any]:
    """``"mujoco.noise.tau_J_std=0.1"`` → nested dict; the value is parsed as JSON, else kept as a string."""
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected section.key=value")
    key, raw = text.split("=", 1)
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    out: dict[str, Any] = {}
    node = out
    parts = key.strip().split(".")
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    node[parts[-1]] = value
    return out


def load(file: str | Path | None = None, overrides: list[dict[str, Any]] | None = None) -> ServerConfig:
    """Defaults, then ``file`` (TOML or JSON), then each override in order; validated."""
    data: dict[str, Any] = {}
    if file:
        p = Path(file)
        try:
            text = p.read_text()
        except OSError as exc:
            raise ConfigError(f"--config {p}: cannot read it ({exc.strerror})") from None
        try:
            data = json.loads(text) if p.suffix == ".json" else tomllib.loads(text)
        except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
            raise ConfigError(f"--config {p}: not valid {'JSON' if p.suffix == '.json' else 'TOML'}: {exc}") from None
    for o in overrides or []:
        data = _merge(data, o)
    config: ServerConfig = from_dict(ServerConfig, data)
    return config.validate()
