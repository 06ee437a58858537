"""SCHED_FIFO refused: ``--realtime fifo`` says why and how to get it; ``auto`` goes on."""

from __future__ import annotations

import errno
import logging

import pytest

from halfstep.config import TimingSettings
from halfstep.realtime.scheduling import TimingError, TimingMode, setup_scheduling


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
