"""Homing ramped motors on switches, the whole path in virtual time: the
``Session``, a ``StepTimer`` on a ``SimRobot`` whose simulated switch cuts
the runs it watches, one lead ahead as in ``serve`` (decisions.md 8 and 9,
docs/protocol.md 1.4.4). What a stop, or a ``HOME`` itself, does to a motor
that is moving with ``accel``: it slows down at ``A``, and the switch is
watched all the way, so no motor ever travels past its switch unseen."""

from __future__ import annotations

from typing import Any

from halfstep.config import parse_config
from halfstep.config.sim import SimSettings
from halfstep.engine.session import Held
from halfstep.protocol.replies import OK, Error, Reply, Status
from realtime.rig import MS, Rig

S = 1000 * MS
# The switch 1200 half-steps below the start; the seek at home_period 2
# (500 half-steps a second), reached from rest at A = 2000 in 0.25 s; a
# stop at that speed needs 500**2 / (2 * 2000) = 62.5 half-steps to rest.
SWITCH = {"endstop": -1200, "home": "L", "accel": 2000}


def rig_for(motor1: dict[str, Any]) -> Rig:
    cfg = parse_config({"motor": {"1": motor1}})
    rig = Rig(arm=cfg.arm)
    settings = cfg.robot_settings["sim"]
    assert isinstance(settings, SimSettings)
    rig.robot.switches[:] = settings.switches
    return rig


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
