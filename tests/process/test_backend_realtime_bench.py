"""The real-time comparisons of ``stewartd bench backends --realtime S`` run end to end.

Short form (two 0.5 s pairs): the numbers mean little at that length, so only that each
backend's comparison runs the shared interleaved pairs and reports them, the emulator's and
the burner's CPU share beside each, is checked; the floors are the bench's.
"""

from __future__ import annotations

import pytest

from controller.bench import backend_can, backend_daq

RUNS = {
    "can": lambda: backend_can.realtime_can(backend_can.CAN_CONFIG, 1.0, 0.5),
    "daq": lambda: backend_daq.realtime_daq(backend_daq.DAQ_CONFIG, 1.0, 0.5),
}


@pytest.mark.parametrize("name", sorted(RUNS))
def test_each_backend_runs_the_same_interleaved_comparison_with_its_emulator(
    name: str, capsys
) -> None:
    RUNS[name]()
    out = capsys.readouterr().out
    assert f"{name} real time: 2 × (0.5 s loop on {name}, 0.5 s machine alone)" in out
    assert "  1: loop " in out and "  2: loop " in out
    assert out.count(" µs busy) ") == 2
    assert out.count("the emulator's CPU while the loop ticked ") == 2
    assert out.count("% + burner ") == 2
    assert f"floor {name} misses ≤ machine alone (" in out
