"""Homing on switches, the whole path in virtual time, exactly: the
``Session`` (engine/homing.py's machine), a ``StepTimer`` on a ``SimRobot``
whose simulated switches cut the homing runs (decisions.md 9,
docs/protocol.md 1.4.4). Every path: success, each ``ERR``, a stop in each
phase, groups."""

from __future__ import annotations

from typing import Any

import pytest

from halfstep.config import Config, parse_config
from halfstep.config.sim import SimSwitch
from halfstep.engine.outcomes import Held, Outcome
from halfstep.engine.plan import RunStarted
from halfstep.protocol.model import Motor
from halfstep.protocol.replies import OK, Counters, Error, Reply, Status
from realtime.rig import LEAD, MS, Rig, switched_rig

S = 1000 * MS


def config(motors: dict[str, dict[str, Any]], **top: Any) -> Config:
    return parse_config({"motor": motors, **top})


def submit(rig: Rig, line: str, at_ns: int | None = None) -> Outcome:
    """``line`` at ``at_ns`` (default: now), without waiting for a held reply."""
    return rig.submit(line, rig.now_ns if at_ns is None else at_ns)


def answer(rig: Rig, outcome: Outcome, until_ns: int) -> Reply | None:
    """The reply of ``outcome`` once time reaches ``until_ns`` (``None``: none yet)."""
    if not isinstance(outcome, Held):
        return outcome.reply
    rig.run_to(until_ns)
    got = rig.answers.pop(outcome.ticket, None)
    return None if got is None else got.reply


def status(rig: Rig) -> dict[str, str]:
    reply = rig.line("STATUS", rig.now_ns)
    assert isinstance(reply, Status)
    return dict(reply.fields)


def first_step_ns(rig: Rig, motor: int) -> int:
    return min(s.due_ns for s in rig.robot.steps if s.motor == motor)


def last_step_ns(rig: Rig, motor: int) -> int:
    return max(s.due_ns for s in rig.robot.steps if s.motor == motor)


DONE_WHEN = {"1": {"endstop": -1200, "home": "L", "max": 500}}


def test_the_issue_scenario_home_then_soft_limits() -> None:
    rig = switched_rig(config(DONE_WHEN))
    assert rig.line("HOME 1", 0) == OK
    # Seek 1200 at period 2 (2 ms), back off 100 at 2 ms, touch 100 at 4 ms.
    now = status(rig)
    assert (now["1.position"], now["1.homed"], now["1.moving"]) == ("0", "true", "false")
    assert now["1.counter"] == "-1200"
    assert rig.made()[1] == -1200  # the driver's own count: at the switch
    assert rig.line("HOME HERE 1", rig.now_ns) == OK
    made = rig.made()[1]
    assert rig.line("C!W!1,R,H,600,1", rig.now_ns) == Error(
        "soft limit: motor 1 would reach 600, its max is 500"
    )
    rig.run_to(rig.now_ns + 1 * S)
    assert rig.made()[1] == made  # nothing moved
    assert rig.line("C!W!1,R,U,0,1", rig.now_ns) == OK
    rig.run_to(rig.now_ns + 2 * S)
    now = status(rig)
    assert (now["1.position"], now["1.moving"]) == ("500", "false")
    assert rig.made()[1] == made + 500  # at rest 500 half-steps further, at the limit


def test_each_phase_at_its_speed_and_the_plan_marks_homing_runs() -> None:
    rig = switched_rig(config({"1": {"endstop": -30, "home": "L", "home_backoff": 10}}))
    assert rig.line("HOME", 0) == OK
    starts = [c for batch in rig.sent for c in batch if isinstance(c, RunStarted)]
    # seek (to the switch), back-off, touch (to the switch)
    assert [(c.run.direction, c.run.interval_ns, c.to_switch) for c in starts] == [
        (-1, 2 * MS, True),
        (1, 2 * MS, False),
        (-1, 4 * MS, True),
    ]
    assert starts[2].run.count == 20  # the touch goes twice the back-off at most
    directions = [s.direction for s in rig.robot.steps]
    assert directions == [-1] * 30 + [1] * 10 + [-1] * 10
    assert all(c.expected for c in rig.session.take_corrections())


def test_home_position_is_set_at_the_switch_and_counters_stay_exact() -> None:
    rig = switched_rig(
        config({"2": {"endstop": 250, "home": "R", "home_position": 90, "home_period": 1}})
    )
    rig.line("C!W!2,L,H,50,1", 0)  # it stands at -50 when HOME comes
    reply = rig.line("HOME 2", 20 * MS)
    assert reply == OK
    now = status(rig)
    assert (now["2.position"], now["2.homed"]) == ("90", "true")
    assert rig.made()[2] == 250
    counters = rig.line("I!!", rig.now_ns)
    assert isinstance(counters, Counters)
    assert counters.values[2] == rig.made()[2]  # the count at the edge, exactly
    assert all(c.expected for c in rig.session.take_corrections())


def test_home_stops_the_chain_first() -> None:
    rig = switched_rig(config({"1": {"endstop": -20, "home": "L"}}))
    rig.line("C!W!0,R,U,0,1|3,L,U,0,1", 0)
    outcome = submit(rig, "HOME", 10 * MS)
    assert isinstance(outcome, Held)
    rig.run_to(30 * MS)
    made = rig.made()
    rig.run_to(60 * MS)
    assert rig.made()[0] == made[0]
    assert rig.made()[3] == made[3]  # stopped: only motor 1 moves now
    assert answer(rig, outcome, 2 * S) == OK


def test_groups_in_home_order() -> None:
    cfg = config(
        {
            "0": {"endstop": -10, "home": "L"},
            "1": {"endstop": -40, "home": "L"},
            "2": {"endstop": 20, "home": "R"},
        },
        homing={"home_order": [[1, 2], [0]]},
    )
    rig = switched_rig(cfg)
    assert rig.line("HOME", 0) == OK
    # 1 and 2 together (their first steps at once), then 0 once both are homed.
    assert first_step_ns(rig, 1) == first_step_ns(rig, 2)
    assert first_step_ns(rig, 0) > max(last_step_ns(rig, 1), last_step_ns(rig, 2))
    now = status(rig)
    assert [now[f"{m}.homed"] for m in range(3)] == ["true"] * 3
    assert rig.made()[:3] == [-10, -40, 20]


def test_default_order_is_one_motor_at_a_time_by_number() -> None:
    rig = switched_rig(
        config({"3": {"endstop": 5, "home": "R"}, "1": {"endstop": -5, "home": "L"}})
    )
    assert rig.line("HOME 3,1", 0) == OK
    assert last_step_ns(rig, 1) < first_step_ns(rig, 3)


def test_a_group_member_at_its_switch_waits_for_the_others() -> None:
    cfg = config(
        {"1": {"endstop": -10, "home": "L"}, "2": {"endstop": -60, "home": "L"}},
        homing={"home_order": [[1, 2]]},
    )
    rig = switched_rig(cfg)
    assert rig.line("HOME", 0) == OK
    steps_1 = [s for s in rig.robot.steps if s.motor == 1]
    # Motor 1 stopped at -10 while 2 went on; both backed off only once 2 was there.
    assert [s.direction for s in steps_1[:10]] == [-1] * 10
    steps_2 = [s for s in rig.robot.steps if s.motor == 2]
    assert [s.direction for s in steps_2[:61]] == [-1] * 60 + [1]
    assert steps_1[10].direction == 1
    assert steps_1[10].due_ns == steps_2[60].due_ns  # the back-offs, together
    assert steps_1[10].due_ns > steps_2[59].due_ns
    assert rig.made()[1:3] == [-10, -60]


# -- errors ---------------------------------------------------------------------------


def test_no_switch() -> None:
    rig = switched_rig(config({"1": {"endstop": -10, "home": "L"}}))
    assert rig.line("HOME 1,3", 0) == Error(
        "motor 3 has no switch (endstop) configured; HOME HERE marks motors homed where they stand"
    )
    plain = Rig()
    assert plain.line("HOME", 0) == Error(
        "no motor has a switch (endstop) configured; HOME HERE marks motors homed where they stand"
    )


def test_switch_not_found_within_home_travel() -> None:
    rig = switched_rig(config({"1": {"endstop": -1200, "home": "L", "home_travel": 300}}))
    reply = rig.line("HOME 1", 0)
    assert reply == Error("motor 1: switch not found within home_travel (300 half-steps)")
    assert rig.made()[1] == -300
    now = status(rig)
    assert (now["1.homed"], now["1.moving"], now["chain"]) == ("false", "false", "0")
    rig.run_to(rig.now_ns + 1 * S)
    assert rig.made()[1] == -300
    assert rig.line("C!W!1,R,H,5,1", rig.now_ns) == OK  # the chain is the user's again


def test_default_travel_is_the_range_and_a_back_off() -> None:
    cfg = config({"1": {"endstop": -5000, "home": "L", "min": -400, "max": 500}})
    assert cfg.arm[Motor(1)].home is not None
    assert cfg.arm[Motor(1)].home.travel == 900 + 100
    rig = switched_rig(cfg)
    assert rig.line("HOME", 0) == Error(
        "motor 1: switch not found within home_travel (1000 half-steps)"
    )


def test_switch_stuck() -> None:
    rig = switched_rig(config({"1": {"endstop": -10, "home": "L"}}))
    rig.robot.switches[1] = SimSwitch(-10, -1, stuck=True)
    assert rig.line("HOME 1", 0) == Error(
        "motor 1: switch stuck: still pressed after backing off 100 half-steps"
    )
    assert rig.made()[1] == 100  # pressed at once: no seek step, the back-off, no touch step
    assert status(rig)["1.homed"] == "false"


def test_switch_not_found_again_on_the_touch() -> None:
    rig = switched_rig(config({"1": {"endstop": -10, "home": "L", "home_backoff": 5}}))
    outcome = submit(rig, "HOME 1", 0)
    rig.run_to(30 * MS)  # the seek is over (10 steps of 2 ms), the back-off under way
    assert rig.made()[1] > -10
    rig.robot.switches[1] = None  # the switch breaks
    assert answer(rig, outcome, 1 * S) == Error(
        "motor 1: switch not found again within 10 half-steps"
    )
    assert rig.made()[1] == -10 + 5 - 10


# -- while homing ------------------------------------------------------------------------


def test_lines_while_homing() -> None:
    rig = switched_rig(config({"1": {"endstop": -1000, "home": "L"}}))
    outcome = submit(rig, "HOME", 0)
    rig.run_to(100 * MS)
    assert submit(rig, "C!W!0,R,H,5,1").reply == Error(  # type: ignore[union-attr]
        "homing in progress; a stop (C!W!A,N,H,0,1) cancels it"
    )
    for line in ("A!W!0,R,H,5,1", "M!W!0,R,H,5,1", "HOME HERE", "HOME 1"):
        assert submit(rig, line).reply.message.startswith("homing in progress")  # type: ignore[union-attr]
    info = submit(rig, "I!!").reply  # type: ignore[union-attr]
    assert isinstance(info, Counters)
    assert -60 <= info.values[1] <= -45
    assert submit(rig, "C!!").reply == OK  # type: ignore[union-attr]
    assert isinstance(submit(rig, "STATUS").reply, Status)  # type: ignore[union-attr]
    assert answer(rig, outcome, 5 * S) == OK
    now = status(rig)
    assert (now["1.position"], now["1.homed"]) == ("0", "true")
    assert rig.made()[1] == -1000


@pytest.mark.parametrize(
    ("stop_ms", "phase"),
    [(50, "seek"), (2 * 20 + 100, "back-off"), (2 * 20 + 2 * 100 + 100, "touch")],
)
def test_a_stop_in_each_phase_cancels_the_homing(stop_ms: int, phase: str) -> None:
    rig = switched_rig(config({"1": {"endstop": -20, "home": "L"}}))
    outcome = submit(rig, "HOME 1", 0)
    stop = submit(rig, "C!W!A,N,H,0,1", stop_ms * MS)
    assert stop.reply == OK  # type: ignore[union-attr]
    assert answer(rig, outcome, rig.now_ns) == Error("motor 1: homing cancelled by a stop")
    rig.run_to(rig.now_ns + LEAD + 1 * MS)
    made = rig.made()[1]
    rig.run_to(rig.now_ns + 1 * S)
    assert rig.made()[1] == made  # nothing moves any more
    assert status(rig)["1.homed"] == "false"
    assert rig.line("C!W!1,R,H,3,1", rig.now_ns) == OK


def test_a_stop_between_groups_keeps_the_motors_homed_so_far() -> None:
    cfg = config(
        {"0": {"endstop": -10, "home": "L"}, "4": {"endstop": -2000, "home": "L"}},
    )
    rig = switched_rig(cfg)
    outcome = submit(rig, "HOME", 0)
    rig.run_to(1 * S)
    assert submit(rig, "C!W!4,N,H,0,1").reply == OK  # type: ignore[union-attr]
    assert answer(rig, outcome, rig.now_ns) == Error("motor 4: homing cancelled by a stop")
    now = status(rig)
    assert (now["0.homed"], now["4.homed"]) == ("true", "false")


def test_reinit_and_a_fault_cancel_the_homing() -> None:
    rig = switched_rig(config({"1": {"endstop": -500, "home": "L"}}))
    outcome = submit(rig, "HOME", 0)
    assert rig.line("R!!", 100 * MS) == OK
    assert answer(rig, outcome, rig.now_ns) == Error("motor 1: homing cancelled by R!!")
    outcome = submit(rig, "HOME", 200 * MS)
    rig.session.robot_fault("the board went away", 300 * MS)
    rig.deliver()
    assert answer(rig, outcome, rig.now_ns) == Error(
        "motor 1: homing cancelled by a robot fault: the board went away"
    )
    assert rig.line("HOME", rig.now_ns) == Error(
        "robot fault: the board went away; send R!! to re-initialise it"
    )


def test_homing_is_not_held_back_by_soft_limits() -> None:
    # Limits that always hold, and the switch well outside them: the seek,
    # back-off and touch cross them; afterwards they hold again.
    cfg = config({"1": {"endstop": -300, "home": "L", "min": -100, "max": 100, "limits": "always"}})
    rig = switched_rig(cfg)
    assert rig.line("HOME", 0) == OK
    assert rig.made()[1] == -300
    assert rig.line("C!W!1,R,H,101,1", rig.now_ns) == Error(
        "soft limit: motor 1 would reach 101, its max is 100"
    )


def test_homed_again_after_a_first_homing() -> None:
    rig = switched_rig(config({"1": {"endstop": -50, "home": "L", "min": -10, "max": 1000}}))
    assert rig.line("HOME", 0) == OK
    assert rig.line("C!W!1,R,H,200,1", rig.now_ns) == OK
    rig.run_to(rig.now_ns + 1 * S)
    # Homed, with min -10: the switch (200 below) lies past it, yet HOME reaches it.
    assert rig.line("HOME", rig.now_ns) == OK
    assert status(rig)["1.position"] == "0"
    assert rig.made()[1] == -50
