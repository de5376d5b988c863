"""An in-process server without the network: backend, model, engine, telemetry — for unit tests."""

from __future__ import annotations

import numpy as np

from vilc.protocol import codec, skill_pb2
from vilc.server import config as config_mod
from vilc.server import kernels
from vilc.server import description
from vilc.server.backends.mujoco import MujocoBackend
from vilc.server.skills import build
from vilc.server.skills.engine import Engine
from vilc.server.telemetry import Telemetry


class Harness:
    def __init__(self, **overrides) -> None:
        self.cfg = config_mod.load(overrides=[overrides] if overrides else None)
        kernels.configure(self.cfg.kernels)  # as the server does, before anything of the tick is built
        self.desc = description.panda()
        self.backend = MujocoBackend(self.desc, self.cfg)
        self.model = self.backend.make_model(self.cfg.mujoco.gripper_width)  # as the server does
        self.telemetry = Telemetry(10.0, self.cfg.tick_s)
        self.statuses: list[skill_pb2.SkillStatus] = []
        self.engine = Engine(self.desc, self.model, self.cfg, self.telemetry, self.statuses.append)
        self.ctx = build.BuildContext(self.desc, self.cfg)
        self.state = self.backend.start()
        self.engine.start(self.state)

    def submit(self, request: skill_pb2.SkillRequest) -> int:
        return self.engine.submit(build.build(request, self.ctx))

    def run(self, ticks: int) -> None:
        for _ in range(ticks):
            self.state = self.backend.read()
            self.backend.write(self.engine.tick(self.state))

    def columns(self) -> dict[str, np.ndarray]:
        return codec.state_columns(self.telemetry.history())

    def last_status(self, skill_id: int) -> skill_pb2.SkillStatus:
        return [s for s in self.statuses if s.skill_id == skill_id][-1]
