"""Homing ramped motors on switches, the whole path in virtual time: the
``Session``, a ``StepTimer`` on a ``SimRobot`` whose simulated switch cuts
the runs it watches, one lead ahead as in ``serve`` (decisions.md 8 and 9,
docs/protocol.md 1.4.4). What a stop, or a ``HOME`` itself, does to a motor
that is moving with ``accel``: it slows down at ``A``, and the switch is
watched all the way, so no motor ever travels past its switch unseen."""

from __future__ import annotations

from itertools import pairwise
from typing import Any

import pytest

from halfstep.config import parse_config
from halfstep.engine.outcomes import Held
from halfstep.protocol.replies import OK, Error, Reply, Status
from realtime.rig import MS, Rig, switched_rig

S = 1000 * MS
# The switch 1200 half-steps below the start; the seek at home_period 2
# (500 half-steps a second), reached from rest at A = 2000 in 0.25 s; a
# stop at that speed needs 500**2 / (2 * 2000) = 62.5 half-steps to rest.
SWITCH = {"endstop": -1200, "home": "L", "accel": 2000}


def rig_for(motor1: dict[str, Any]) -> Rig:
    return switched_rig(parse_config({"motor": {"1": motor1}}))


def status(rig: Rig) -> dict[str, str]:
    reply = rig.line("STATUS", rig.now_ns)
    assert isinstance(reply, Status)
    return dict(reply.fields)


def home_reply(rig: Rig, ticket: int) -> Reply:
    return rig.answers.pop(ticket).reply  # type: ignore[union-attr]


def test_a_stop_during_a_ramped_seek_near_the_switch_stops_at_the_switch() -> None:
    # At 2.48 s the motor is about 1,177 half-steps down, 23 from its switch,
    # at 500 a second: slowing to rest takes 63, past the switch. The
    # slow-down is watched as the seek was: the switch stops it dead there.
    rig = rig_for(SWITCH)
    home = rig.submit("HOME 1", 0)
    assert isinstance(home, Held)
    assert rig.line("C!W!A,N,U,0,1", 2480 * MS) == OK
    assert home_reply(rig, home.ticket) == Error("motor 1: homing cancelled by a stop")
    rig.run_to(5 * S)
    assert rig.made()[1] == -1200  # at the switch, never past it
    assert min(-s.direction for s in rig.robot.steps) == 1  # never a step back either
    now = status(rig)
    assert (now["1.counter"], now["1.position"], now["1.moving"]) == ("-1200", "-1200", "false")
    assert (now["1.homed"], now["1.uncertain"]) == ("false", "false")


def positions(rig: Rig, motor: int) -> list[int]:
    """Where the robot's ``motor`` stood after each of its steps, in order."""
    here, out = 0, []
    for step in rig.robot.steps:
        if step.motor == motor:
            here += step.direction
            out.append(here)
    return out


def test_a_stop_during_a_ramped_seek_far_from_the_switch_slows_to_rest() -> None:
    # At 1 s (1.003 s with the lead) the motor is about 438 down at 500 a
    # second: it slows to rest 63 further, as any stop (decisions.md 8).
    rig = rig_for(SWITCH)
    home = rig.submit("HOME 1", 0)
    assert isinstance(home, Held)
    assert rig.line("C!W!A,N,H,0,1", 1 * S) == OK
    assert home_reply(rig, home.ticket) == Error("motor 1: homing cancelled by a stop")
    rig.run_to(3 * S)
    made = rig.made()[1]
    assert -440 - 63 <= made <= -436 - 62
    assert status(rig)["1.counter"] == str(made)
    # At rest it is watched no more: a move toward the switch is an
    # ordinary one (no switch cuts it; the simulated motor goes past).
    assert rig.line("C!W!1,L,H,800,1", rig.now_ns) == OK
    rig.run_to(6 * S)
    assert rig.made()[1] == made - 800


def test_a_stop_during_a_ramped_touch_near_the_switch_stops_at_the_switch() -> None:
    # Seek 1200 (2.6375 s with its ramp up: 62.5 half-steps in 0.25 s, then
    # 1137.5 at 2 ms), back off 100 (slowing to rest on it), then the touch
    # at 4 ms (250 a second: 15.6 half-steps to rest). A stop 5 half-steps
    # before the switch: the switch stops it.
    rig = rig_for({**SWITCH, "home_backoff": 100})
    home = rig.submit("HOME 1", 0)
    assert isinstance(home, Held)
    while len(positions(rig, 1)) < 1200 + 100 + 95:  # the touch at -1195
        rig.run_to(rig.now_ns + MS)
    assert positions(rig, 1)[-1] == -1195
    assert rig.line("C!W!A,N,H,0,1", rig.now_ns) == OK
    assert home_reply(rig, home.ticket) == Error("motor 1: homing cancelled by a stop")
    rig.run_to(rig.now_ns + 2 * S)
    assert min(positions(rig, 1)) == -1200
    assert rig.made()[1] == -1200
    assert status(rig)["1.counter"] == "-1200"


def test_a_move_back_during_the_watched_slow_down_starts_from_the_switch() -> None:
    # The stop, then at once a move up: the motor first slows to rest (still
    # toward the switch, still watched: the switch stops it there), then
    # makes its 50 half-steps up from the switch. The count agrees, and the
    # driver's cut at the switch is no news (no unexpected correction).
    rig = rig_for(SWITCH)
    home = rig.submit("HOME 1", 0)
    assert isinstance(home, Held)
    assert rig.line("C!W!A,N,U,0,1", 2480 * MS) == OK
    assert rig.line("C!W!1,R,H,50,1", 2490 * MS) == OK
    rig.run_to(5 * S)
    assert min(positions(rig, 1)) == -1200
    assert rig.made()[1] == -1150
    assert status(rig)["1.counter"] == "-1150"
    assert all(c.expected for c in rig.session.take_corrections())


def test_a_move_on_toward_the_switch_during_the_watched_slow_down_stops_there() -> None:
    rig = rig_for(SWITCH)
    home = rig.submit("HOME 1", 0)
    assert isinstance(home, Held)
    assert rig.line("C!W!A,N,U,0,1", 2480 * MS) == OK
    assert rig.line("C!W!1,L,U,0,1", 2490 * MS) == OK  # before it came to rest
    rig.run_to(5 * S)
    assert rig.made()[1] == -1200
    now = status(rig)
    assert (now["1.counter"], now["1.moving"]) == ("-1200", "false")


def gaps_ns(rig: Rig, motor: int) -> list[int]:
    due = [s.due_ns for s in rig.robot.steps if s.motor == motor]
    return [b - a for a, b in pairwise(due)]


def test_home_while_moving_fast_toward_the_switch_slows_into_the_seek() -> None:
    # 1,000 half-steps a second toward a switch far away when HOME comes: the
    # chain stops and the seek starts at that instant, the same direction,
    # so the motor slows at A to the seek's 500 a second with no rest in
    # between (decisions.md 8): 187.5 half-steps in 0.25 s, then 2 ms each.
    rig = rig_for({"endstop": -3000, "home": "L", "accel": 2000})
    assert rig.line("C!W!1,L,U,0,1", 0) == OK
    home = rig.submit("HOME 1", 1 * S)
    assert isinstance(home, Held)
    rig.run_to(1 * S)
    at_home = len(positions(rig, 1))
    assert at_home == 747  # the U began one lead (3 ms) after 0; HOME takes effect at 1.003 s
    rig.run_to(2 * S)
    seek = gaps_ns(rig, 1)[at_home - 1 : at_home + 400]
    assert max(seek) == 2 * MS  # never slower than the seek: no stop
    assert seek[-1] == 2 * MS and min(seek) >= MS
    rig.run_to(10 * S)
    assert home_reply(rig, home.ticket) == OK
    assert rig.made()[1] == -3000
    assert status(rig)["1.position"] == "0"


def test_home_while_moving_fast_close_to_the_switch_stops_dead_at_it() -> None:
    # 50 half-steps from the switch at 1,000 a second: slowing to the seek's
    # 500 takes 187.5, so the switch comes first, at about 894 a second. The
    # seek is watched from its first step: the switch stops the motor dead
    # there (an endstop does no better), and the back-off and the slow
    # touch find the edge: the motor is homed exactly on it.
    rig = rig_for({"endstop": -753 - 50, "home": "L", "accel": 2000, "home_backoff": 40})
    assert rig.line("C!W!1,L,U,0,1", 0) == OK
    home = rig.submit("HOME 1", 1 * S)
    assert isinstance(home, Held)
    rig.run_to(5 * S)
    assert home_reply(rig, home.ticket) == OK
    assert min(positions(rig, 1)) == -803  # never past the switch
    at_switch = positions(rig, 1).index(-803)
    assert MS < gaps_ns(rig, 1)[at_switch - 1] < 2 * MS  # faster than the seek
    assert rig.made()[1] == -803
    now = status(rig)
    assert (now["1.position"], now["1.counter"], now["1.homed"]) == ("0", "-803", "true")


@pytest.mark.parametrize("line", ["HOME", "HOME 1"])
def test_home_stops_a_motor_of_a_later_group_at_its_switch(line: str) -> None:
    # HOME stops the chain first: motor 2, going 1,000 half-steps a second
    # toward its switch 53 away, slows down at A (250 half-steps to rest)
    # while motor 1 homes. That slow-down is watched: the switch stops it
    # there, and its own turn then finds it on the switch, backs off and
    # touches: homed exactly on it, never past it. With HOME 1 it is not
    # homed, but stopped on its switch all the same.
    cfg = parse_config(
        {
            "motor": {
                "1": {"endstop": -20, "home": "L"},
                "2": {"endstop": -800, "home": "L", "accel": 2000, "home_backoff": 40},
            }
        }
    )
    rig = switched_rig(cfg)
    assert rig.line("C!W!2,L,U,0,1", 0) == OK
    home = rig.submit(line, 1 * S)
    assert isinstance(home, Held)
    rig.run_to(5 * S)
    assert home_reply(rig, home.ticket) == OK
    assert min(positions(rig, 2)) == -800
    now = status(rig)
    if line == "HOME":
        assert (now["2.position"], now["2.counter"], now["2.homed"]) == ("0", "-800", "true")
    else:
        assert (now["2.position"], now["2.counter"], now["2.homed"]) == ("-800", "-800", "false")
        assert rig.made()[2] == -800
    assert (now["1.position"], now["1.homed"]) == ("0", "true")
