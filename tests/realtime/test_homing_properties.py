"""Homing, soft limits, ramps and the chain together, the whole path in
virtual time (decisions.md 8 and 9): random scripts of ``HOME``, ``HOME
HERE``, ``C!!``, stops, ``R!!`` and chain modifiers on an arm whose base and
shoulder have switches (ramped or not) and soft limits that hold once homed.

The robot is the judge (``rig.py``: a ``StepTimer`` on a recording
``SimRobot`` whose switches cut the runs the session marks). Once every
motor is at rest:

- each ``STATUS`` counter is the robot's steps since the last ``C!!`` (the
  steps due by the instant it took effect, one lead after its arrival);
- each position is the robot's steps plus what homing set: a ``HOME`` that
  answered ``OK`` left its motor on its switch at ``home_position``, a
  ``HOME HERE`` where the motor stood; nothing else moves it;
- no position is uncertain and no fault is raised (the robot is exact);
- after a motor's ``HOME`` or ``HOME HERE``, no step of it takes it outside
  its soft limits.
"""

from __future__ import annotations

from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from halfstep.config import parse_config
from halfstep.engine.outcomes import Held
from halfstep.engine.plan import Run, RunStarted
from halfstep.protocol.replies import Status
from realtime.rig import LEAD, MS, Rig, switched_rig
from rigs.lines import chain_line

S = 1000 * MS
ENDSTOP = -60  # both switches, below the start, pressed at it and below
HOME_POSITION = {0: 0, 1: 10}
TOUCH_NS = 4 * MS  # the touch: at twice home_period (2), 1 ms a half-step at period 1
BOUNDS = {0: (0, 150), 1: (5, 90)}


def _config(accel: list[int | None]) -> dict[str, Any]:
    motors: dict[str, Any] = {}
    for motor in (0, 1):
        keys: dict[str, Any] = {
            "endstop": ENDSTOP,
            "home": "L",
            "home_backoff": 6,
            "home_travel": 400,
            "home_position": HOME_POSITION[motor],
            "min": BOUNDS[motor][0],
            "max": BOUNDS[motor][1],
        }
        if accel[motor] is not None:
            keys["accel"] = accel[motor]
        motors[str(motor)] = keys
    return {"motor": motors}


_VALUES = st.sampled_from(["0", "1", "7", "40", "120", "0.05", "0.3"])


_LINES = chain_line(
    values=_VALUES,
    units="HSU",
    motors="012",
    most=2,
    words=(
        "HOME",
        "HOME 1",
        "HOME 0,1",
        "HOME HERE",
        "HOME HERE 0",
        "C!!",
        "C!W!A,N,H,0,1",
        "C!W!A,N,U,0,1",
        "R!!",
        "STATUS",
    ),
    one_word_in=3,
)


_GAPS = st.sampled_from([0, 2 * MS, 20 * MS, 100 * MS, 400 * MS])


def _due_by(rig: Rig, motor: int, t_ns: int) -> int:
    """The robot's net steps of ``motor`` due at or before ``t_ns``."""
    return sum(s.direction for s in rig.robot.steps if s.motor == motor and s.due_ns <= t_ns)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.sampled_from([None, 2000, 50_000, 10**6]), min_size=2, max_size=2),
    st.lists(st.tuples(_GAPS, _LINES), max_size=10),
)
def test_counters_positions_and_limits_follow_the_robot(
    accel: list[int | None], script: list[tuple[int, str]]
) -> None:
    rig = switched_rig(parse_config(_config(accel)))
    homes: dict[int, tuple[list[int], int]] = {}  # ticket -> (its motors, instant)
    # Per motor, in order, on the engine's time line (arrival plus the lead):
    # (instant, "here", 0) a HOME HERE; (instant, "home", 0) a HOME began, its
    # limits off; (instant, "homed", since) a HOME answered with the motor
    # homed (on its switch, or untouched if a stop came before its turn).
    events: dict[int, list[tuple[int, str, int]]] = {0: [], 1: []}
    resets: list[int] = []
    now = 0

    def collect() -> None:
        for ticket in [t for t in homes if t in rig.answers]:
            named, since = homes.pop(ticket)
            del rig.answers[ticket]
            # OK, or an ERR naming one motor: the others may be homed all the same.
            state = rig.line("STATUS", rig.now_ns)
            assert isinstance(state, Status)
            for motor in named:
                if state.get(f"{motor}.homed") == "true":
                    events[motor].append((rig.now_ns + LEAD, "homed", since))

    for gap, text in script:
        now += gap
        rig.run_to(now)
        collect()
        if text.startswith("HOME") and not text.startswith("HOME HERE"):
            outcome = rig.submit(text, now)
            if isinstance(outcome, Held):
                named = [int(m) for m in (text[5:].split(",") if text[5:] else ["0", "1"])]
                homes[outcome.ticket] = (named, now + LEAD)
                for motor in named:
                    events[motor].append((now + LEAD, "home", 0))
            continue
        reply = rig.line(text, now)
        if text == "C!!":
            resets.append(now + LEAD)
        if text.startswith("HOME HERE") and type(reply).__name__ == "Ok":
            for motor in map(int, text[10:].split(",") if text[10:] else ["0", "1"]):
                events[motor].append((now + LEAD, "here", 0))
    rig.run_to(now + 30 * S)
    collect()
    end = now + 30 * S + 1
    rig.line("C!W!A,N,H,0,1", end)  # a U still going, or a HOME still seeking: stopped
    rig.run_to(end + 30 * S)
    collect()
    reply = rig.line("STATUS", rig.now_ns)
    assert isinstance(reply, Status)
    fields = dict(reply.fields)
    assert fields["fault"] == "false"
    made = rig.made()
    for motor in range(6):
        assert fields[f"{motor}.moving"] == "false"
        assert fields[f"{motor}.uncertain"] == "false", fields
        before = _due_by(rig, motor, resets[-1]) if resets else 0
        assert int(fields[f"{motor}.counter"]) == made[motor] - before, (motor, fields)
    # Each motor's frames (from when, position - robot's net steps) and
    # whether its limits hold (from when), read from its events once the
    # robot has made every step.
    marks: dict[int, list[tuple[int, int]]] = {0: [], 1: []}
    # The touches: homing runs toward the switch at twice the seek's period
    # (no line of the script moves that slowly).
    touches: dict[int, list[Run]] = {0: [], 1: []}
    for change in (c for batch in rig.sent for c in batch):
        if not isinstance(change, RunStarted) or not change.to_switch:
            continue
        if change.run.motor < 2 and change.run.interval_ns == TOUCH_NS:
            touches[change.run.motor].append(change.run)
    holds: dict[int, list[tuple[int, bool]]] = {0: [(0, False)], 1: [(0, False)]}
    for motor in (0, 1):
        for t, kind, since in events[motor]:
            if kind == "here":
                marks[motor].append((t, HOME_POSITION[motor] - _due_by(rig, motor, t)))
                holds[motor].append((t, True))
            elif kind == "home":
                holds[motor].append((t, False))
            elif any(since < run.first_ns <= t for run in touches[motor]):
                # Found on its switch by its touch: there at ``home_position``.
                assert _due_by(rig, motor, t) == ENDSTOP, (motor, events)
                marks[motor].append((t, HOME_POSITION[motor] - ENDSTOP))
                holds[motor].append((t, True))
            else:  # its turn never came: homed as before
                assert holds[motor][-2][1], (motor, events)  # before the HOME began
                holds[motor].append((t, True))
    for motor in (0, 1):
        offset = marks[motor][-1][1] if marks[motor] else 0
        assert int(fields[f"{motor}.position"]) == made[motor] + offset, (motor, marks, fields)
        assert fields[f"{motor}.homed"] == ("true" if holds[motor][-1][1] else "false")
        low, high = BOUNDS[motor]
        # Every step while the limits hold, in the frame then in force.
        here = 0
        for step in rig.robot.steps:
            if step.motor != motor:
                continue
            here += step.direction
            if [h for t, h in holds[motor] if t <= step.due_ns][-1]:
                frame = [o for t, o in marks[motor] if t <= step.due_ns][-1]
                assert low <= here + frame <= high, (motor, step, here, marks, holds)
