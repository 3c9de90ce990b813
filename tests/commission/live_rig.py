"""The live commissioning form in one process: the daemon's Loop with the table's channels
on the simulated rig, ticking in a thread of its own on a simulated clock, gated as the
daemon's lockstep gate is (it runs on only once the session has acted on every row), and a
:class:`~controller.commission.live.LiveSession` reading it through a region mapping of
its own, as the commissioning process does."""

from __future__ import annotations

import threading
import time
from typing import Any

from controller.commission.excite import commission_config
from controller.commission.live import LiveSession
from controller.config.backend import rig_io
from controller.config.records import RigConfig
from controller.ipc import commission_table as ct
from controller.ipc.protocol import Command, LoopState
from controller.ipc.region import Shared
from controller.law.channels import make_channels
from controller.loop.clock import SimClock
from controller.loop.commission import TableChannels
from controller.loop.cycle import Loop
from hal.sim import SimBackend

STEP_TICKS = 50


class Pipe:
    """The companion's end as the session sees it: what it sent, and what to say to it."""

    def __init__(self) -> None:
        self.sent: list[dict[str, Any]] = []
        self.inbox: list[dict[str, Any]] = []

    def send(self, message: dict[str, Any]) -> None:
        self.sent.append(message)

    def poll(self, timeout: float = 0.0) -> bool:
        return bool(self.inbox)

    def recv(self) -> dict[str, Any]:
        return self.inbox.pop(0)


class LiveRig:
    """Use as a context manager: ``session`` is engaged and holds every leg at home."""

    def __init__(self, config: RigConfig, from_truth: bool = True) -> None:
        cc = commission_config(config)
        self.shared = Shared.create(telemetry_rows=65536)
        self.table = self.shared.commission
        self.table.enable(True)
        channels = TableChannels(make_channels(cc), cc, self.table)
        backend = SimBackend(cc.hal.params, rig_io(config))
        self.loop = Loop(cc, backend, SimClock(), shared=self.shared, channels=channels)
        self.loop.request(Command.ENGAGE)
        self.loop.run_until(lambda: self.loop.state == LoopState.ENGAGED, 30.0)
        assert self.loop.state == LoopState.ENGAGED, self.loop.supervisor.describe()
        self.pipe = Pipe()
        self.session = LiveSession(config, Shared.attach(self.shared.name), self.pipe, from_truth)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._tick, daemon=True)
        self.thread.start()
        self.session.start()

    def _tick(self) -> None:
        table, loop = self.table, self.loop
        while not self._stop.is_set() and not loop.finished:
            behind = table.word(ct.ACTIVE) and table.word(ct.SEEN) < self.shared.tick()
            if behind:
                time.sleep(0.0002)
                continue
            loop.run(max_ticks=STEP_TICKS)
            self.loop.telemetry()  # the companion's drain (its own reader position)

    def __enter__(self) -> LiveRig:
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self.thread.join(10.0)
        self.session.shared.close()
        self.loop.close()
        self.shared.close()
        self.shared.unlink()
