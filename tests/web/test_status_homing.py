"""The status message's homing fields (docs/web.md, section 4): ``homing``,
and per motor ``switch`` and ``limits_hold``, from the session itself."""

from __future__ import annotations

from halfstep.config import parse_config
from halfstep.engine.outcomes import Held
from halfstep.engine.session import Session
from halfstep.web.status import status_body, take_sample


def test_switch_limits_hold_and_homing() -> None:
    arm = parse_config(
        {"motor": {"1": {"endstop": -10, "home": "L", "max": 5}, "2": {"min": -3}}}
    ).arm
    session = Session(arm, 0)
    body = status_body(take_sample(session, 0), arm)
    motors = body["motors"]
    assert [m["switch"] for m in motors] == [False, True, False, False, False, False]
    assert [m["limits_hold"] for m in motors] == [False] * 6
    assert body["homing"] is False
    assert session.answer("HOME HERE 2", 0) is not None
    assert isinstance(session.line("HOME 1", 0), Held)
    body = status_body(take_sample(session, 0), arm)
    assert body["homing"] is True
    assert [m["limits_hold"] for m in body["motors"]][:3] == [False, False, True]
