"""The real-time comparisons of ``stewartd bench backends --realtime S`` run end to end.

Short form (1 s a phase): the numbers mean little at that length, so only that each
comparison runs its two phases and reports them is checked; the floors are the bench's.
"""

from __future__ import annotations

from controller.bench import backend_can, backend_daq


def test_the_can_real_time_comparison_runs_the_machine_alone_then_the_loop(capsys) -> None:
    backend_can.realtime_can(backend_can.CAN_CONFIG, 1.0)
    out = capsys.readouterr().out
    assert "machine alone (100 µs busy a tick):" in out
    assert "loop on CAN:" in out and "floor CAN misses ≤ machine alone" in out


def test_the_daq_real_time_comparison_runs_the_machine_alone_then_the_loop(capsys) -> None:
    backend_daq.realtime_daq(backend_daq.DAQ_CONFIG, 1.0, 1.0)
    out = capsys.readouterr().out
    assert "machine alone" in out and "loop on the DAQ" in out
