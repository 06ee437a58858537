"""The klipper driver on a bad wire and a failing MCU: losses, naks, shutdowns, stalls."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from halfstep.engine.plan import RunDone, RunStarted
from halfstep.robots import RobotError
from halfstep.robots.klipper.driver import KlipperRobot

from .fake_mcu import McuShutdown
from .rig import MS, Rig, step_pin


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    rig = Rig.make(tmp_path)
    yield rig
    rig.robot.close()
    rig.mcu.close()


def _fault(rig: Rig, duration_ns: int = 20 * MS) -> RobotError:
    with pytest.raises(RobotError) as caught:
        rig.advance(duration_ns)
    return caught.value


def _stop(rig: Rig) -> list[RunDone]:
    with rig.mcu.serving():
        return rig.robot.halt()


@pytest.mark.parametrize("fault", ["lose_inbound", "corrupt_inbound", "lose_outbound"])
def test_lost_and_corrupted_blocks_are_sent_again(rig: Rig, fault: str) -> None:
    # Three blocks in a row lost: sent again after 2 + 4 + 8 ms (backing off).
    # A block whose steps are due before it gets through shuts the MCU down
    # (docs/klipper.md, "Limits"): the run starts 60 ms ahead here.
    run = rig.run(0, 400, after_ns=60 * MS)
    setattr(rig.mcu, fault, 3)
    rig.start(run)
    rig.advance(500 * MS, step_ns=MS)
    assert len(rig.steps(0)) == 400
    assert rig.done_for([run]) == {run.run_id: 400}
    assert rig.robot.transport.retransmits > 0
    rig.assert_healthy()


def test_a_nak_makes_the_window_go_again_at_once(rig: Rig) -> None:
    before = rig.robot.transport.retransmits
    rig.mcu.corrupt_inbound = 1  # the MCU naks the block at once
    run = rig.run(1, 10, after_ns=3 * MS)
    rig.start(run)
    # Without waiting for a timeout: the nak is read on the next poll.
    rig.advance(MS, step_ns=MS)
    assert rig.robot.transport.retransmits > before
    rig.advance(50 * MS)
    assert rig.done_for([run]) == {run.run_id: 10}
    rig.assert_healthy()


def test_a_second_host_joins_the_running_mcu_without_reconfiguring(rig: Rig) -> None:
    run = rig.run(0, 5)
    rig.start(run)
    rig.advance(30 * MS)
    assert rig.robot.connector.reconfigured == 1
    rig.robot.close()
    seq = rig.mcu.expect_seq
    assert seq != 0
    robot = KlipperRobot(rig.robot.settings, rig.clock)
    with rig.mcu.serving():
        robot.open()
    try:
        assert robot.connector.reconfigured == 0  # same CRC: reused
        assert rig.mcu.boots == 1
        rig.robot = robot
        rig.runs_again(0, 7, 30 * MS, direction=-1)
        assert rig.mcu.stepper_on(step_pin(0)).position == -2
        rig.assert_healthy()
    finally:
        robot.close()


def test_another_configuration_on_the_mcu_is_replaced(rig: Rig, tmp_path: Path) -> None:
    rig.robot.close()
    from dataclasses import replace

    settings = replace(rig.robot.settings, motors=rig.robot.settings.motors[:2])
    robot = KlipperRobot(settings, rig.clock)
    with rig.mcu.serving():
        robot.open()
    try:
        assert rig.mcu.boots == 2  # restarted, then configured
        assert robot.connector.reconfigured == 1
        assert len(rig.mcu.steppers) == 2
    finally:
        robot.close()


def test_shutdown_mid_run_is_a_fault_and_r_restarts_the_firmware(rig: Rig) -> None:
    runs = [rig.run(m, None) for m in range(3)]
    rig.start(*runs)
    rig.advance(40 * MS)
    with pytest.raises(McuShutdown):
        rig.mcu.shutdown("Timer too close")
    rig.mcu.settle()
    error = _fault(rig)
    assert "the MCU shut down: Timer too close" in str(error)
    done = _stop(rig)
    assert {d.run_id: d.steps for d in done} == {
        r.run_id: len(rig.steps(m)) for m, r in enumerate(runs)
    }
    # R!!
    with rig.mcu.serving():
        rig.robot.reinit()
    assert rig.mcu.boots == 2
    assert rig.mcu.shutdown_reason is None
    assert rig.robot.connector.restarts == 1
    rig.runs_again(2, 12, 40 * MS)
    rig.assert_healthy()


def test_linux_mcu_is_restarted_with_config_reset(tmp_path: Path) -> None:
    rig = Rig.make(tmp_path, linux=True)
    try:
        with pytest.raises(McuShutdown):
            rig.mcu.shutdown("Command request")
        rig.mcu.settle()
        _fault(rig)
        _stop(rig)
        with rig.mcu.serving():
            rig.robot.reinit()
        assert rig.mcu.boots == 2
        assert rig.robot.dictionary.has("config_reset")
    finally:
        rig.robot.close()
        rig.mcu.close()


def test_an_mcu_found_shut_down_at_open_is_restarted(tmp_path: Path) -> None:
    rig = Rig.make(tmp_path)
    try:
        rig.robot.close()
        with pytest.raises(McuShutdown):
            rig.mcu.shutdown("Move queue overflow")
        robot = KlipperRobot(rig.robot.settings, rig.clock)
        with rig.mcu.serving():
            robot.open()
        rig.robot = robot
        assert rig.mcu.boots == 2
        assert rig.mcu.shutdown_reason is None
    finally:
        rig.robot.close()
        rig.mcu.close()


def test_the_port_closing_is_a_fault_and_r_reconnects(rig: Rig) -> None:
    run = rig.run(0, None)
    rig.start(run)
    rig.advance(30 * MS)
    made = len(rig.steps(0))
    rig.mcu.unplug()
    error = _fault(rig)
    assert "went away" in str(error) or "closed" in str(error)
    done = _stop(rig)
    assert [d.run_id for d in done] == [run.run_id]
    assert done[0].steps >= made  # counted by the ticks: the MCU cannot be asked
    # Plugged in again (a fresh board):
    rig.mcu._boot()
    with rig.mcu.serving():
        rig.robot.reinit()
    rig.runs_again(0, 3, 30 * MS)


def test_reinit_with_no_mcu_says_why(rig: Rig) -> None:
    rig.mcu.unplug()
    with pytest.raises(RobotError):
        rig.advance(5 * MS)
    rig.robot.halt()
    from dataclasses import replace

    rig.robot.settings = replace(rig.robot.settings, connect_timeout_ns=200 * MS)
    with pytest.raises(RobotError) as caught:
        rig.robot.reinit()
    assert "cannot open the MCU's serial port" in str(caught.value)


def test_a_host_stall_longer_than_the_lead_corrects_the_counts(rig: Rig) -> None:
    # The cut arrives 30 ms late (lead: 5 ms): steps past it were made; the
    # driver reports them, no limit is reached.
    from halfstep.engine.plan import RunCut

    run = rig.run(3, None)
    rig.start(run)
    rig.advance(50 * MS)
    at = rig.clock.now - 30 * MS
    rig.execute([RunCut(run.run_id, run.motor, run.steps_until(at), at)])
    rig.advance(10 * MS)
    (done,) = [d for d in rig.done if d.run_id == run.run_id]
    assert done.steps == len(rig.steps(3)) > run.steps_until(at)
    rig.assert_healthy()


def test_a_host_stall_longer_than_the_queue_is_a_fault_not_a_shutdown(rig: Rig) -> None:
    run = rig.run(2, None)
    rig.start(run)
    rig.advance(20 * MS)
    # The host sleeps 400 ms: the MCU runs out of queued steps (250 ms).
    rig.clock.now += 400 * MS
    rig.mcu.settle()
    with pytest.raises(RobotError) as caught:
        rig.robot.poll(rig.clock.now)
    assert "fell" in str(caught.value) and "behind" in str(caught.value)
    done = _stop(rig)
    assert done == [RunDone(run.run_id, run.motor, 1, len(rig.steps(2)))]
    rig.assert_healthy()


def test_dead_mans_switch_stops_the_motors_when_the_host_goes_quiet(rig: Rig) -> None:
    runs = [rig.run(m, None) for m in range(6)]
    rig.start(*runs)
    rig.advance(20 * MS)
    quiet_from = rig.clock.now
    rig.clock.now += 900 * MS  # the host is frozen (or dead)
    rig.mcu.settle()
    deadman = rig.robot.settings.deadman_ns
    for m in range(6):
        last = rig.steps(m)[-1]
        assert rig.mcu.ns_of(last.tick) <= quiet_from + deadman + MS
    assert all(t.triggers == 1 for t in rig.mcu.trsyncs.values())
    with pytest.raises(RobotError) as caught:
        rig.robot.poll(rig.clock.now)
    assert "dead man's switch" in str(caught.value)
    done = _stop(rig)
    assert {d.run_id: d.steps for d in done} == {
        r.run_id: len(rig.steps(m)) for m, r in enumerate(runs)
    }
    rig.assert_healthy()


def test_a_silent_mcu_is_a_fault(rig: Rig) -> None:
    run = rig.run(0, None)
    rig.start(run)
    rig.advance(10 * MS)
    rig.mcu.mute = True
    with pytest.raises(RobotError) as caught:
        rig.advance(5000 * MS, step_ns=10 * MS)
    assert "stopped answering" in str(caught.value)
    rig.robot.halt()


def test_a_lost_report_of_a_stop_is_asked_for_again(rig: Rig) -> None:
    from halfstep.engine.plan import RunCut

    run = rig.run(1, None)
    rig.start(run)
    rig.advance(50 * MS)
    at = rig.clock.now - 10 * MS  # late: the motor is stopped at once
    rig.mcu.lose_outbound = 2  # the trigger's ack and its trsync_state report
    rig.execute([RunCut(run.run_id, run.motor, run.steps_until(at), at)])
    rig.advance(400 * MS)
    assert rig.done_for([run]) == {run.run_id: len(rig.steps(1))}
    assert rig.mcu.sent("trsync_trigger")[-1]["reason"] == 3  # asked again
    rig.runs_again(1, 5, 30 * MS)
    rig.assert_healthy()


def test_a_plan_change_after_a_host_stall_reads_the_acks_before_writing(rig: Rig) -> None:
    """The acks of what was sent before a stall are waiting on the port: a
    plan change that comes first reads them, and sends no copies of blocks
    the MCU already has (at 250000 baud a window's copy takes the wire from
    the runs)."""
    from halfstep.engine.plan import RunCut

    run = rig.run(1, None, after_ns=10 * MS)
    rig.start(run)
    rig.advance(30 * MS, step_ns=MS)
    before = rig.robot.transport.retransmits
    other = rig.run(2, 50, after_ns=10 * MS)
    rig.execute([RunStarted(other)])  # a block the MCU acks at once
    rig.mcu.settle()
    # The host stalls 20 ms (ten times the shortest retransmit timeout);
    # the plan change is the first call after it.
    rig.clock.now += 20 * MS
    rig.mcu.settle()
    at = rig.clock.now + 10 * MS
    rig.execute([RunCut(run.run_id, run.motor, run.steps_until(at), at)])
    assert rig.robot.transport.retransmits == before
    rig.advance(100 * MS, step_ns=MS)
    assert rig.done_for([other]) == {other.run_id: 50}
    rig.assert_healthy()
