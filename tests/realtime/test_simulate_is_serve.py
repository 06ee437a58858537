"""``simulate`` answers exactly what ``serve`` answers (issue 20, "One path").

Both run the one ``Session``: ``simulate`` with no robot and no lead, in the
script's time; ``serve`` through its shell, here the rig (the session, the
robot in this process, a number for the time), one lead ahead of the motors,
with the robot's step-rate limit and a catch-up budget (its turns cost no
time here: what a slow catch-up does is tests/engine/test_session.py's).
For random scripts and configurations (the arm's intervals, ramps, soft
limits, the limit, the lead, the budget), every reply is the same, in order.

One exception, by the rules: a halt (``R!!``) stops the motors at once, not
one lead later, and the counters then count the steps really made
(decisions.md 3); with a lead those differ from the ideal timeline, so
``R!!`` is drawn only when the lead is 0.

Homing too: with switches on some motors (``sim``'s, ``[motor.N] endstop``)
the scripts draw ``HOME``, ``HOME n``, ``HOME HERE`` and stops among the
moves, and ``simulate`` (which homes with no lead) is compared with
``serve`` run with no lead either (a lead delays each homing move by the
rules); the switches are near, so each ``HOME`` is over in a few steps.
"""

from __future__ import annotations

from decimal import Decimal
from fractions import Fraction

from hypothesis import event, given, settings
from hypothesis import strategies as st

from halfstep.cli.simulate import HOME_WAIT_NS, ScriptLine, run_script
from halfstep.config import Config, parse_config
from halfstep.config.sim import SimSettings
from halfstep.engine.outcomes import Held
from halfstep.protocol.arm import DEFAULT_ARM, ArmSpec, MotorSpec
from halfstep.protocol.replies import OK, format_reply
from halfstep.protocol.words import HomeSwitch, word_of

from .rig import MS, Rig

S = 1000 * MS

_VALUES = st.sampled_from(["0", "0.0", "1", "2.5", "4", "12", "0.003", "0.02"])
_PERIODS = st.sampled_from(["1", "1", "1.5", "3"])


@st.composite
def _instruction(draw: st.DrawFn) -> str:
    motor = draw(st.sampled_from("012345A"))
    rotation = draw(st.sampled_from("LRNI"))
    unit = "U" if rotation == "I" else draw(st.sampled_from("HSU" if motor in "5A" else "HDSU"))
    value = "0" if unit == "U" else draw(_VALUES)
    if unit == "S" and value in ("12", "4", "2.5", "1"):
        value = "0.01"  # seconds: keep the scripts short
    return f"{motor},{rotation},{unit},{value},{draw(_PERIODS)}"


@st.composite
def _line(draw: st.DrawFn, reinit: bool) -> str:
    kind = draw(st.integers(0, 11))
    if kind == 10:  # the server's words (docs/protocol.md 1.4)
        words = ["STATUS", "HOME HERE", "HOME HERE 1,2", "HOME HERE 0", "HOME", "home here 9"]
        return draw(st.sampled_from(words))
    if kind == 0:
        return draw(st.sampled_from(["I!!", "C!!", "R!!" if reinit else "I!!"]))
    if kind == 1:
        return draw(st.sampled_from(["C!W!9,R,H,1,1", "A!X!0,R,H,1,1", "I!! ", "0,R,T,1,1"]))
    body = "|".join(draw(st.lists(_instruction(), min_size=1, max_size=3)))
    return f"{draw(st.sampled_from('CAM'))}!{draw(st.sampled_from('WND'))}!{body}"


@st.composite
def _case(draw: st.DrawFn) -> tuple[ArmSpec, int, int, int | None, list[tuple[int, str]]]:
    intervals = draw(
        st.lists(st.sampled_from(["0.001", "0.0005", "0.0001"]), min_size=6, max_size=6)
    )
    # Soft limits on some motors (engine/limits.py): none, after HOME HERE, or always.
    limits = st.sampled_from([(None, None), (None, None), (-20, 30), (0, 5), (-3, None)])
    bounds = draw(st.lists(limits, min_size=6, max_size=6))
    always = draw(st.lists(st.booleans(), min_size=6, max_size=6))
    # Ramps on some motors (decisions.md 8): steep enough to matter in a short script.
    ramps = st.sampled_from([None, None, Fraction(2000), Fraction(10**6), Fraction(4 * 10**6)])
    accels = draw(st.lists(ramps, min_size=6, max_size=6))
    arm = ArmSpec(
        tuple(
            MotorSpec(
                spec.name,
                Fraction(interval),
                spec.halfsteps_per_degree,
                low,
                high,
                is_always,
                accel=accel,
            )
            for spec, interval, (low, high), is_always, accel in zip(
                DEFAULT_ARM.motors, intervals, bounds, always, accels, strict=True
            )
        )
    )
    rate = draw(st.sampled_from([1_500, 4_000, 20_000, 100_000]))
    lead = draw(st.sampled_from([0, 0, 3 * MS, 5 * MS]))
    budget = draw(st.sampled_from([None, 1, 3, 64]))
    gaps = st.sampled_from([0, 0, 250_000, MS, 2 * MS, 7 * MS])
    script = draw(st.lists(st.tuples(gaps, _line(reinit=lead == 0)), max_size=25))
    return arm, rate, lead, budget, script


def _script(gaps: list[tuple[int, str]]) -> list[ScriptLine]:
    """The drawn lines, each ``gap`` after the one before, then an ``I!!``
    and a ``STATUS`` 50 ms after the last."""
    script: list[ScriptLine] = []
    now = 0
    for number, (gap, text) in enumerate(gaps, 1):
        now += gap
        script.append(ScriptLine(number, now, text))
    script.append(ScriptLine(len(script) + 1, now + 50 * MS, "I!!"))
    script.append(ScriptLine(len(script) + 1, now + 50 * MS, "STATUS"))
    return script


@settings(max_examples=200, deadline=None)
@given(_case())
def test_simulate_answers_what_serve_answers(
    case: tuple[ArmSpec, int, int, int | None, list[tuple[int, str]]],
) -> None:
    arm, rate, lead, budget, gaps = case
    script = _script(gaps)

    simulated: list[str] = []
    run_script(script, arm, simulated.append, max_step_rate=rate)

    rig = Rig(arm=arm, lead_ns=lead, max_step_rate=rate, sets_per_turn=budget)
    served = [format_reply(rig.line(line.command, line.t_ns)) for line in script]
    assert [text.split(" ", 1)[1].rstrip("\n") for text in simulated] == served


def test_a_catch_up_and_the_rate_limit_answer_alike() -> None:
    """The cases the property draws rarely together: lines held behind a
    chain of instant sets (a budget of one set a turn), and a refusal."""
    lines = ["C!W!0,R,H,3,1", *["A!W!1,R,H,0,1"] * 10, "A!W!2,R,H,2,1"]
    script = [ScriptLine(n, 0, text) for n, text in enumerate(lines, 1)]
    script += [
        ScriptLine(20, 4 * MS, "I!!"),
        ScriptLine(21, 4 * MS, "M!W!A,R,U,0,1"),
        ScriptLine(22, 4 * MS, "M!W!3,R,U,0,1"),
        ScriptLine(23, 9 * MS, "I!!"),
    ]
    simulated: list[str] = []
    run_script(script, DEFAULT_ARM, simulated.append, max_step_rate=2_500)
    rig = Rig(lead_ns=3 * MS, max_step_rate=2_500, sets_per_turn=1)
    served = [format_reply(rig.line(line.command, line.t_ns)) for line in script]
    assert served[-4:] == [
        "OK 0:3 1:0 2:1 3:0 4:0 5:0",
        "ERR too fast: this would make 6,000 half-steps a second in all; this robot's step "
        "clock keeps up with 2,500 (slow it with a larger period, or move fewer motors at once)",
        "OK",
        "OK 0:3 1:0 2:2 3:5 4:0 5:0",
    ]
    assert [text.split(" ", 1)[1].rstrip("\n") for text in simulated] == served


def test_homing_with_ramps_ends_alike_once_at_rest() -> None:
    """``simulate`` homes on ``sim``'s switches with no lead, ``serve`` one
    lead behind the engine: each homing move starts a lead later there, so
    the ``HOME``'s reply and an ``I!!`` during it differ in time; once every
    motor is at rest, the counters and the positions are the same. Here both
    ramped motors move when ``HOME`` comes (one away from its switch, one
    toward it), and a ``C!!`` comes during the homing."""
    cfg = parse_config(
        {
            "motor": {
                "0": {"endstop": 200, "home": "R", "home_backoff": 10, "accel": 3000},
                "1": {"endstop": -800, "home": "L", "home_backoff": 20, "accel": 2000},
            }
        }
    )
    settings = cfg.robot_settings["sim"]
    assert isinstance(settings, SimSettings)
    lines = [(0, "C!W!0,L,U,0,1|1,L,U,0,2"), (S, "HOME"), (S + 200 * MS, "C!!")]
    script = [ScriptLine(n, t, text) for n, (t, text) in enumerate(lines, 1)]
    script += [ScriptLine(4, 40 * S, "I!!"), ScriptLine(5, 40 * S, "STATUS")]
    simulated: list[str] = []
    run_script(script, cfg.arm, simulated.append, switches=settings.switches)
    rig = Rig(arm=cfg.arm)
    rig.robot.switches[:] = settings.switches
    served = []
    for line in script:
        outcome = rig.submit(line.command, line.t_ns)
        if not isinstance(outcome, Held):
            served.append(format_reply(outcome.reply))  # type: ignore[union-attr]
    replies = [text.split(" ", 1)[1].rstrip("\n") for text in simulated]
    assert [r for r in replies if r != "OK"][-2:] == served[-2:]
    assert "0.homed=true" in served[-1] and "1.homed=true" in served[-1]
    assert [a.reply for a in rig.answers.values()] == [OK]  # the HOME's


# -- homing on switches ----------------------------------------------------------------

_HOME_WORDS = ["HOME", "HOME", "HOME 1", "HOME 0,2", "HOME 3", "HOME HERE", "HOME HERE 2"]
_STOPS = ["C!W!A,N,H,0,1", "C!W!A,N,U,0,1", "C!W!1,N,H,0,1", "M!W!2,N,H,0,1"]


@st.composite
def _homing_line(draw: st.DrawFn) -> str:
    kind = draw(st.integers(0, 5))
    if kind == 0:
        return draw(st.sampled_from(_HOME_WORDS))
    if kind == 1:
        return draw(st.sampled_from(_STOPS))
    return draw(_line(reinit=True))


@st.composite
def _switched_motor(draw: st.DrawFn) -> dict[str, object]:
    motor: dict[str, object] = {
        "interval": Decimal(draw(st.sampled_from(["0.001", "0.0005", "0.0001"])))
    }
    accel = draw(st.sampled_from([None, None, 2000, 10**6, 4 * 10**6]))
    if accel is not None:
        motor["accel"] = accel
    bounds = draw(st.sampled_from([(None, None), (None, None), (-20, 30), (0, 5), (-3, None)]))
    for key, bound in zip(("min", "max"), bounds, strict=True):
        if bound is not None:
            motor[key] = bound
    if draw(st.booleans()):
        motor["limits"] = "always"
    if draw(st.integers(0, 2)):  # a switch, near: a seek of a few half-steps
        endstop = draw(st.integers(-12, 12))
        toward = "L" if endstop <= 0 else "R"
        wrong = draw(st.integers(0, 5)) == 0  # now and then the wrong way: not found
        motor["endstop"] = endstop
        motor["home"] = {"L": "R", "R": "L"}[toward] if wrong else toward
        motor["home_backoff"] = draw(st.sampled_from([2, 5]))
        motor["home_travel"] = draw(st.sampled_from([20, 40]))
        motor["home_period"] = Decimal(draw(st.sampled_from(["1", "2"])))
    return motor


@st.composite
def _homing_case(draw: st.DrawFn) -> tuple[Config, int, int | None, list[tuple[int, str]]]:
    motors = {str(m): draw(_switched_motor()) for m in range(6)}
    if not any("endstop" in motor for motor in motors.values()):
        motors["1"].update(endstop=-5, home="L", home_backoff=2, home_travel=20)
    cfg = parse_config({"motor": motors})
    rate = draw(st.sampled_from([1_500, 4_000, 20_000, 100_000]))
    budget = draw(st.sampled_from([None, 1, 3, 64]))
    gaps = st.sampled_from([0, 0, 250_000, MS, 2 * MS, 7 * MS, 30 * MS])
    script = draw(st.lists(st.tuples(gaps, _homing_line()), max_size=20))
    # One HOME at least, anywhere (before, among or after the moves).
    home = draw(st.sampled_from(_HOME_WORDS[:5]))
    script.insert(draw(st.integers(0, len(script))), (draw(gaps), home))
    return cfg, rate, budget, script


def _served(rig: Rig, script: list[ScriptLine]) -> list[str]:
    """The replies ``serve`` gives ``script``'s lines, in the order ``simulate``
    writes them: each line's at its instant, as from a connection of its own,
    and a ``HOME``'s when it comes (a stop's cancel: just before the stop's)."""
    out: list[str] = []
    homes: set[int] = set()

    def homes_answered() -> None:
        for ticket in [t for t in rig.answers if t in homes]:
            homes.discard(ticket)
            out.append(format_reply(rig.answers.pop(ticket).reply))  # type: ignore[union-attr]

    for line in script:
        if isinstance(word_of(line.command), HomeSwitch):
            outcome = rig.submit(line.command, line.t_ns)
            homes_answered()
            if isinstance(outcome, Held):
                homes.add(outcome.ticket)
            else:
                out.append(format_reply(outcome.reply))
            continue
        rig.run_to(line.t_ns)
        homes_answered()
        reply = rig.line(line.command, line.t_ns)
        homes_answered()
        out.append(format_reply(reply))
    end = rig.now_ns + HOME_WAIT_NS
    while homes and rig.now_ns < end:
        rig.run_to(rig.now_ns + 100 * MS)
        homes_answered()
    return out


@settings(max_examples=120, deadline=None)
@given(_homing_case())
def test_simulate_answers_what_serve_answers_when_homing(
    case: tuple[Config, int, int | None, list[tuple[int, str]]],
) -> None:
    """``HOME`` on ``sim``'s switches, in the lines drawn: ``simulate`` homes
    with no lead, so ``serve`` is run with none too (with a lead each homing
    move starts a lead later there, and an ``I!!`` during it differs by the
    rules: ``test_homing_with_ramps_ends_alike_once_at_rest``); the budget,
    the limit, ramps, soft limits and stops are drawn as above."""
    cfg, rate, budget, gaps = case
    script = _script(gaps)
    settings_ = cfg.robot_settings["sim"]
    assert isinstance(settings_, SimSettings)

    simulated: list[str] = []
    run_script(script, cfg.arm, simulated.append, max_step_rate=rate, switches=settings_.switches)

    rig = Rig(arm=cfg.arm, lead_ns=0, max_step_rate=rate, sets_per_turn=budget)
    rig.robot.switches[:] = settings_.switches
    served = _served(rig, script)
    homed = [line for line in script if isinstance(word_of(line.command), HomeSwitch)]
    event(f"HOME lines: {min(len(homed), 3)}")
    event(f"homed: {'.homed=true' in served[-1]}")
    assert [text.split(" ", 1)[1].rstrip("\n") for text in simulated] == served


def test_a_stop_that_leaves_a_homing_motor_at_rest_unwatches_it_at_once() -> None:
    """A stop cancels a ``HOME`` the instant its touch starts (a ramped motor
    still at rest), and a move toward the switch comes at that same instant:
    the motor is at rest, so the move is a plain one that goes past the
    switch, in ``simulate`` as in ``serve`` (``serve`` runs a timer turn
    between the two lines; the watch must not depend on it)."""
    motors: dict[str, dict[str, object]] = {str(m): {} for m in range(6)}
    motors["0"] = {
        "interval": Decimal("0.0005"),
        "accel": 10**6,
        "endstop": 4,
        "home": "R",
        "home_backoff": 2,
        "home_travel": 20,
        "home_period": Decimal("2"),
    }
    cfg = parse_config({"motor": motors})
    # The seek touches at 4 (4.5 ms), the back-off makes its last step at
    # 7.5 ms and the touch starts from rest then: the stop comes with it.
    script = _script([(0, "HOME"), (7_500_000, "C!W!A,N,H,0,1"), (0, "C!W!0,R,U,0,1")])
    settings_ = cfg.robot_settings["sim"]
    assert isinstance(settings_, SimSettings)
    simulated: list[str] = []
    run_script(script, cfg.arm, simulated.append, max_step_rate=4000, switches=settings_.switches)
    rig = Rig(arm=cfg.arm, lead_ns=0, max_step_rate=4000)
    rig.robot.switches[:] = settings_.switches
    served = _served(rig, script)
    assert [text.split(" ", 1)[1].rstrip("\n") for text in simulated] == served
    # 50 ms of the move at 2,000 half-steps a second from 2, after the ramp
    assert served[-2] == "OK 0:100 1:0 2:0 3:0 4:0 5:0"
