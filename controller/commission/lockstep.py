"""Commissioning in lockstep: the daemon's own loop on the simulated rig, on a simulated clock.

:class:`LockstepSession` builds the :class:`~controller.loop.cycle.Loop` the daemon runs (its
supervisor, sequencer, law and backend) with the commissioning limits
(:func:`~controller.commission.excite.commission_config`) and
:class:`~controller.commission.excite.CommissionChannels`, engages it as the companion does,
and then runs one test at a time, reading each test's samples back from the loop's
telemetry rows. The operator's confirmations of a leg's stroke (the sensor check) are the
simulated rig's true stroke, rounded to the gauge's resolution: what a gauge at the leg reads.
"""

from __future__ import annotations

import numpy as np

from controller.commission.excite import CommissionChannels, Test, commission_config
from controller.config.backend import rig_io
from controller.config.records import RigConfig
from controller.ipc.protocol import COL_FAULT, COL_TRUE_STROKE, Command, LoopState
from controller.law.channels import make_channels
from controller.loop.clock import SimClock
from controller.loop.cycle import Loop
from hal.sim import SimBackend

__all__ = ["CommissionAbortedError", "LockstepSession"]

CHUNK_TICKS = 250
ENGAGE_TIMEOUT_S = 30.0
ARRIVE_TOLERANCE_M = 0.0003
"""A move has arrived when the stroke is this close to its target (m)."""


class CommissionAbortedError(RuntimeError):
    """The loop latched a fault (or did not engage): commissioning stops, the valves are null."""


class LockstepSession:
    """The commissioning loop on ``config``'s simulated rig (``hal.sim`` with its per-leg keys
    and faults). Use as a context manager; every method runs loop ticks and returns the rows
    of the telemetry they produced (the loop's own columns, :mod:`controller.ipc.protocol`)."""

    def __init__(self, config: RigConfig) -> None:
        if config.hal.backend != "sim":
            raise ValueError(f"--lockstep runs the simulated rig; {config.source} has backend "
                             f"{config.hal.backend!r}")  # fmt: skip
        self.config = commission_config(config)
        self.rig_config = config
        self.period_s = self.config.loop.period_s
        self.backend = SimBackend(self.config.hal.params, rig_io(config))  # the real end stops
        self.channels = CommissionChannels(make_channels(self.config), self.config)
        self.loop = Loop(
            self.config, self.backend, SimClock(), channels=self.channels,
            telemetry_rows=4 * CHUNK_TICKS,
        )  # fmt: skip
        self.ticks = 0
        self.injects = True
        """Runs :attr:`~controller.commission.excite.Test.inject` (the margin test)."""
        try:
            self._engage()
            self.channels.adapt = False
        except BaseException:
            self.loop.close()
            raise

    def __enter__(self) -> LockstepSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.loop.close()

    def _engage(self) -> None:
        loop = self.loop
        loop.request(Command.ENGAGE)
        done = loop.run_until(lambda: loop.state != LoopState.ENGAGING and loop.ticks > 1,
                              ENGAGE_TIMEOUT_S)  # fmt: skip
        if not done or loop.state != LoopState.ENGAGED:
            raise CommissionAbortedError(f"the loop did not engage: {loop.supervisor.describe()}")
        loop.telemetry()

    def _ticks(self, count: int, until=None) -> np.ndarray:
        """Run up to ``count`` ticks (stop early once ``until()``); the rows they produced."""
        rows, done, loop = [], 0, self.loop
        while done < count:
            chunk = min(CHUNK_TICKS, count - done)
            if until is None:
                done += loop.run(max_ticks=chunk)
                stop = False
            else:
                before = loop.ticks
                stop = loop.run_until(until, chunk * self.period_s)
                done += loop.ticks - before
            part = loop.telemetry()
            if len(part):
                rows.append(part)
                if np.any(part[:, COL_FAULT]):
                    raise CommissionAbortedError(loop.supervisor.describe())
            if stop:
                break
        self.ticks += done
        return np.concatenate(rows) if rows else np.empty((0, 0))

    def hold(self, seconds: float) -> np.ndarray:
        """Every leg holds where it is told (``channels.hold_m``) for ``seconds``."""
        return self._ticks(round(seconds / self.period_s))

    def move(self, leg: int, target_m: float, settle_s: float = 0.2) -> np.ndarray:
        """Ramp leg ``leg``'s hold position to ``target_m`` and wait until it is there and
        ``settle_s`` more (the others hold)."""
        self.channels.hold_m[leg] = target_m
        limit = abs(target_m - self.loop.y[leg]) / self.channels.ramp_m_s + 5.0

        def there() -> bool:
            return abs(self.loop.y[leg] - target_m) < ARRIVE_TOLERANCE_M

        self._ticks(round(limit / self.period_s), until=there)
        return self.hold(settle_s)

    def run(self, test: Test) -> tuple[np.ndarray, str]:
        """Run ``test`` to its end; (its rows, why it ended)."""
        self.channels.start(test)
        limit = round((test.duration_s + 1.0) / self.period_s)
        rows = self._ticks(limit, until=lambda: not self.channels.running)
        return rows, self.channels.ended

    def confirm(self, leg: int, rows: np.ndarray) -> float:
        """The operator's gauge at leg ``leg`` over ``rows``: the true stroke's mean, to the
        gauge's resolution (m)."""
        res = self.config.commission.gauge_resolution_m
        return round(float(np.mean(rows[:, COL_TRUE_STROKE + leg])) / res) * res
