"""The live commissioning form without the daemon: the loop's table channels
(controller/loop/commission.py) driven through the region's commissioning table by a
LiveSession (controller/commission/live.py), on the simulated rig (tests/commission/live_rig.py)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from controller.commission.excite import CLOSED, OPEN
from controller.commission.excite import Test as Excitation
from controller.commission.procedure import commission
from controller.commission.report import judge
from controller.commission.truth import perturbed, truth
from controller.config.load import derive, load
from controller.ipc import commission_table as ct
from controller.ipc.protocol import COL_TICK, COL_U, COL_Y, FaultCode
from controller.ipc.region import Shared
from controller.law.channels import make_channels
from controller.loop.commission import TableChannels
from tests.commission.live_rig import LiveRig
from tests.conftest import SIM_YAML
from tests.simrig import allocations

UPRIGHT = SIM_YAML.with_name("sim-upright.yaml")

SOAK = os.environ.get("STEWARTD_SOAK") == "1"
SLOW = pytest.mark.skipif(
    not SOAK, reason="null and sensor: STEWARTD_SOAK=1 (short form: the daemon's null test)"
)


@pytest.fixture(scope="module")
def rig():
    with LiveRig(load(UPRIGHT)) as live:
        yield live


def test_an_open_loop_test_drives_its_leg_with_the_values_written_while_the_others_hold(rig):
    s = rig.session
    s.move(0, 0.0, settle_s=0.05)
    before = np.array(s.loop.y)
    rows, why = s.run(Excitation("level", 0, OPEN, 0.3, lambda t: 1.5, centre_v=0.25))
    assert why == "time"
    assert len(rows) == 302 and np.all(np.diff(rows[:, COL_TICK]) == 1)  # its values, the end
    assert np.allclose(rows[:-1, COL_U], 1.75)  # the centre + the value, every tick
    moved = rows[-1, COL_Y : COL_Y + 6] - before
    assert moved[0] > 0.0003 and np.all(np.abs(moved[1:]) < 0.001)


def test_a_stop_condition_judged_from_the_telemetry_ends_the_test_and_the_leg_holds_there(rig):
    s = rig.session
    s.move(0, 0.0, settle_s=0.05)
    push = Excitation("push", 0, OPEN, 5.0, lambda t: 1.0, stop=lambda t, y, v: y > 0.01)
    rows, why = s.run(push)
    assert why == "stop"
    end = rows[-1, COL_Y]
    assert 0.0095 < end < 0.012  # the stop judged on a noisy row; the values written ahead ran on
    held = s.hold(0.5)
    assert np.all(np.abs(held[:, COL_Y] - end) < 0.0005)


def test_a_closed_loop_test_sets_its_legs_reference(rig):
    s = rig.session
    s.move(1, 0.0, settle_s=0.05)
    rows, why = s.run(Excitation("step", 1, CLOSED, 1.5, lambda t: 0.004))
    assert why == "time"
    assert abs(rows[-1, COL_Y + 1] - 0.004) < 0.001
    assert np.all(np.abs(rows[-1, COL_Y + 2 : COL_Y + 6]) < 0.001)


def test_a_test_the_companion_stops_feeding_ends_starved_and_its_leg_holds(rig):
    s = rig.session
    s.move(2, 0.0, settle_s=0.05)
    table = rig.table
    gen = table.begin(2, OPEN, 0.0, np.full(20, 1.0))  # 20 ticks of values, no end given
    held = s.hold(0.4)
    assert table.ended(gen) is not None and table.ended(gen)[0] == ct.End.STARVED
    at = table.word(ct.END_AT)
    assert np.all(np.abs(held[-100:, COL_Y + 2] - at) < 0.0005)
    s.move(2, 0.0, settle_s=0.05)


def test_the_loop_ends_a_test_at_the_commissioning_window(rig):
    s = rig.session
    window = s.channels.window_m
    rows, why = s.run(Excitation("out", 3, OPEN, 10.0, lambda t: 2.0))
    assert why == "window"
    assert rows[-2, COL_Y + 3] <= window < rows[-1, COL_Y + 3]
    s.move(3, 0.0, settle_s=0.05)


def test_the_table_channels_allocate_nothing_in_a_tick():
    config = load(UPRIGHT)
    shared = Shared.create(telemetry_rows=16)
    try:
        table = shared.commission
        table.enable(True)
        channels = TableChannels(make_channels(config), config, table)
        y, u = [0.0] * 6, [0.0] * 6
        channels.reset(y)
        table.put(ct.ACTIVE, 1.0)
        shared.set_state(3, 0)  # ENGAGED
        table.begin(0, OPEN, 0.1, np.linspace(0.0, 1.0, 5000))
        retained, transient = allocations(lambda k: None, lambda: channels.update(y, y, u),
                                          500, 2000)  # fmt: skip
        assert table.progress(1)[0] > 2000  # the test ran all along
        assert retained < 1024 and transient <= 128  # the law's own: < 2400, <= 48
    finally:
        shared.close()
        shared.unlink()


def test_a_closed_loop_test_adds_its_injected_command_to_the_laws(rig):
    """The margin test's open loop broken at the valve (``Test.inject``): the table's second
    ring, added to the law's command in the tick."""
    s = rig.session
    assert s.injects
    s.move(4, 0.0, settle_s=0.05)
    base = s.hold(0.2)[:, COL_U + 4].mean()
    step = Excitation("inject", 4, CLOSED, 0.5, lambda t: 0.0, inject=lambda t: 0.4)
    rows, why = s.run(step)
    assert why == "time"
    assert rows[2, COL_U + 4] - base > 0.3  # the 0.4 V at once, before the law reacts


def test_a_fault_row_stops_the_session(rig):
    s = rig.session
    rig.loop.request(3)  # ESTOP, as the e-stop word does
    with pytest.raises(Exception, match="ESTOP"):
        s.hold(0.2)
    assert rig.loop.fault == FaultCode.ESTOP


@pytest.mark.slow
@SLOW
def test_the_live_null_and_sensor_tests_meet_their_floors_on_a_perturbed_rig():
    """issue 31's quick form (null, sensor) through the live session, leg 1 of rig seed 3
    (its sensor 0.5 mm off in offset, its null -0.29 V)."""
    short = {"commission": {"confirm_positions_m": [-0.010, 0.010]}}
    config = perturbed(derive(load(UPRIGHT), short), 3)
    with LiveRig(config) as live:
        result = commission(live.session, config, (0,), ("null", "sensor"), quick=True)
    rows = {r.name: r for r in judge(result, truth(config))}
    assert {"null_v", "sensor_gain", "sensor_offset_m"} <= set(rows)
    assert all(r.met for r in rows.values()), rows
