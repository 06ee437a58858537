"""Review findings for the step process: each test shows one bug, now fixed."""

from __future__ import annotations

import functools
import logging
import threading
from collections.abc import Callable, Iterator

import pytest

from halfstep.config import TimingSettings
from halfstep.protocol.arm import DEFAULT_ARM
from halfstep.protocol.replies import OK, Counters
from halfstep.realtime import StepDispatcher, StepProcess
from halfstep.realtime.process import StepClockStopped
from halfstep.robots import SimRobot


def recording_robot(clock_ns: Callable[[], int]) -> SimRobot:
    return SimRobot(clock_ns, record=True)


def unpicklable_result(d: StepDispatcher, now: int) -> object:
    return threading.Lock()  # cannot cross the pipe back


@pytest.fixture
def steps() -> Iterator[StepProcess]:
    process = StepProcess(DEFAULT_ARM, recording_robot, TimingSettings(realtime="off"))
    process.start()
    yield process
    process.stop("test over")


def test_a_call_whose_result_does_not_pickle_raises_and_the_child_serves_on(
    steps: StepProcess,
) -> None:
    # Before the fix the child's reply could not be pickled, the exception
    # escaped its loop and the step clock died: every later line got ERR.
    assert steps.submit("C!W!0,R,U,0,1") == OK
    with pytest.raises(Exception) as raised:
        steps.call(unpicklable_result)
    assert not isinstance(raised.value, StepClockStopped)
    reply = steps.submit("I!!")
    assert isinstance(reply, Counters), reply
    assert steps.submit("C!W!A,N,S,0,1") == OK


def _explode() -> None:
    raise ValueError("this does not load in the step process")


class _Unloadable:
    """Pickles in the parent; unpickling it in the child raises."""

    def __reduce__(self) -> tuple[Callable[[], None], tuple[()]]:
        return (_explode, ())


def takes_unloadable(thing: object, d: StepDispatcher, now: int) -> None:
    return None


def test_a_request_that_does_not_unpickle_in_the_child_raises_and_the_child_serves_on(
    steps: StepProcess,
) -> None:
    # Before the fix the child's recv raised, the exception escaped its loop
    # and the step clock died.
    with pytest.raises(ValueError, match="does not load"):
        steps.call(functools.partial(takes_unloadable, _Unloadable()))
    reply = steps.submit("I!!")
    assert isinstance(reply, Counters), reply


def test_the_dispatcher_heap_stays_bounded_under_reschedules() -> None:
    # Each reschedule leaves a stale heap entry, popped only once it reaches
    # the top. While another motor's live step sits there, the stale entries
    # of a motor told again and again to take a slow step (due far ahead)
    # piled up without bound: one per command.
    clock = [0]
    dispatcher = StepDispatcher(DEFAULT_ARM, SimRobot(lambda: clock[0]), 0)
    assert dispatcher.command("C!W!1,R,U,0,1", 0) == OK
    now = 0
    for _ in range(5000):
        now += 50_000
        assert dispatcher.command("M!D!0,R,H,1,100000000", now) == OK
        dispatcher.next_wake_ns()
    assert len(dispatcher._heap) <= 100
    reply = dispatcher.command("I!!", now)
    assert isinstance(reply, Counters)
    assert reply.values[:2] == (0, 250), "the running motor kept its exact steps"


def test_a_child_log_record_with_the_server_gone_is_no_logging_error(
    capsys: pytest.CaptureFixture[str],
) -> None:
    # The child halts when the server goes away and says so; the log pipe is
    # gone then, and each record came out as a "--- Logging error ---"
    # traceback (BrokenPipeError) on stderr instead of the record itself.
    from multiprocessing import Pipe

    from halfstep.realtime.process import _PipeHandler

    reader, writer = Pipe(duplex=False)
    reader.close()
    handler = _PipeHandler(writer)
    record = logging.LogRecord(
        "halfstep.realtime.dispatcher",
        logging.WARNING,
        __file__,
        1,
        "all motors stopped: %s",
        ("the server process went away",),
        None,
    )
    try:
        handler.handle(record)
    finally:
        writer.close()
    err = capsys.readouterr().err
    assert "Logging error" not in err
    assert "all motors stopped: the server process went away" in err


def _hang(d: StepDispatcher, now: int) -> None:
    import time

    time.sleep(30)  # a child that stops answering


def test_a_child_that_stops_answering_is_killed_and_the_server_goes_on(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    # Before: the parent waited in recv for ever, holding the lock, so the
    # event loop and even the signal handlers were stuck.
    import halfstep.realtime.process as process_module

    monkeypatch.setattr(process_module, "_REPLY_TIMEOUT_S", 1.0)
    steps = StepProcess(DEFAULT_ARM, recording_robot, TimingSettings(realtime="off"))
    steps.start()
    try:
        with caplog.at_level(logging.CRITICAL), pytest.raises(StepClockStopped):
            steps.call(_hang)
        assert "did not answer in 1.0 s; killing it" in caplog.text
        assert steps.pid is not None
        reply = steps.submit("I!!")
        assert reply.__class__.__name__ == "Error"
        assert "the step clock stopped" in getattr(reply, "message", "")
    finally:
        steps.stop("test over")
