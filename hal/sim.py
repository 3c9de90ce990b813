"""Placeholder: the simulated rig backend (being built)."""

from __future__ import annotations

from dataclasses import dataclass

from hal.base import Backend


@dataclass(frozen=True)
class SimParams:
    seed: int = 0


class SimBackend(Backend):
    Params = SimParams
