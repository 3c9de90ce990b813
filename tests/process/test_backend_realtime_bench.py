"""The real-time comparisons of ``stewartd bench backends --realtime S`` run end to end.

Short form (two pairs of short pieces): the numbers mean little at that length, so only that
each backend's comparison runs the shared interleaved pairs and reports them, the emulator's
and the burner's CPU share beside each, is checked; the floors are the bench's. Each
backend's pieces are 0.25 s and its emulator's own share is sampled for 0.25 s, not the
bench's 1 s: two pairs still show the alternation (the second starts with the machine
alone), and nothing here judges the shares' size.
"""

from __future__ import annotations

import pytest

from controller.bench import backend_can, backend_daq

RUNS = {
    "can": (0.25, lambda: backend_can.realtime_can(backend_can.CAN_CONFIG, 0.5, 0.25, 0.25)),
    "daq": (0.25, lambda: backend_daq.realtime_daq(backend_daq.DAQ_CONFIG, 0.5, 0.25, 0.25)),
}


@pytest.mark.parametrize("name", sorted(RUNS))
def test_each_backend_runs_the_same_interleaved_comparison_with_its_emulator(
    name: str, capsys
) -> None:
    piece_s, run = RUNS[name]
    run()
    out = capsys.readouterr().out
    assert (
        f"{name} real time: 2 × ({piece_s:g} s loop on {name}, {piece_s:g} s machine alone)" in out
    )
    assert "  1: loop " in out and "  2: loop " in out
    assert out.count(" µs busy) ") == 2
    assert out.count("the emulator's CPU while the loop ticked ") == 2
    assert out.count("% + burner ") == 2
    assert f"floor {name} misses ≤ machine alone (" in out
