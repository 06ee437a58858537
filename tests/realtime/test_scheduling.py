"""SCHED_FIFO refused: ``--realtime fifo`` says why and how to get it; ``auto`` goes on."""

from __future__ import annotations

import errno
import logging
import sys
from collections.abc import Iterator

import pytest

from halfstep.config import TimingSettings
from halfstep.realtime.scheduling import (
    TIMER_SLACK_NS,
    TimingError,
    TimingMode,
    set_timer_slack_ns,
    setup_scheduling,
    timer_slack_ns,
)


def refuse(policy: int, pid: int, param: object) -> None:
    raise PermissionError(errno.EPERM, "Operation not permitted")


def test_fifo_refused_names_the_reason_and_the_way_to_get_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr("os.sched_setscheduler", refuse)
    with pytest.raises(TimingError) as raised:
        setup_scheduling(TimingSettings(realtime="fifo"))
    message = str(raised.value)
    assert "[Errno" not in message  # the reason in words, not Python's OSError text
    assert "Operation not permitted" in message
    assert "CAP_SYS_NICE" in message
    assert "contrib/" in message  # the systemd unit that grants it
    assert "--realtime auto" in message


def test_auto_refused_goes_on_with_normal_scheduling(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr("os.sched_setscheduler", refuse)
    with caplog.at_level(logging.INFO):
        assert setup_scheduling(TimingSettings(realtime="auto")) is TimingMode.NORMAL
    assert "SCHED_FIFO not permitted (Operation not permitted)" in caplog.text


@pytest.fixture
def slack_restored() -> Iterator[int]:
    """The calling thread's timer slack before the test, set back after it."""
    before = timer_slack_ns()
    yield before
    if before > 0:
        set_timer_slack_ns(before)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl's timer slack is Linux's")
@pytest.mark.parametrize("realtime", ["off", "auto"])
def test_the_step_process_asks_for_no_timer_slack(
    realtime: str, slack_restored: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A normal thread's sleeps may end up to its timer slack late (50 us by
    default): the step process asks for none, with or without SCHED_FIFO."""
    monkeypatch.setattr("os.sched_setscheduler", refuse)
    assert set_timer_slack_ns(50_000)
    assert timer_slack_ns() == 50_000
    assert setup_scheduling(TimingSettings(realtime=realtime)) is TimingMode.NORMAL
    assert timer_slack_ns() == TIMER_SLACK_NS


def test_no_prctl_is_no_error(monkeypatch: pytest.MonkeyPatch) -> None:
    """Where there is no prctl (not Linux), nothing is set and nothing fails."""

    def no_libc(*args: object, **kwargs: object) -> None:
        raise OSError("no libc here")

    monkeypatch.setattr("ctypes.CDLL", no_libc)
    monkeypatch.setattr("os.sched_setscheduler", refuse)
    assert not set_timer_slack_ns(1)
    assert timer_slack_ns() == -1
    assert setup_scheduling(TimingSettings(realtime="auto")) is TimingMode.NORMAL
