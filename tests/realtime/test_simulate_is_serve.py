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
"""

from __future__ import annotations

from fractions import Fraction

from hypothesis import given, settings
from hypothesis import strategies as st

from halfstep.cli.simulate import ScriptLine, run_script
from halfstep.config import parse_config
from halfstep.config.sim import SimSettings
from halfstep.engine.outcomes import Held
from halfstep.protocol.arm import DEFAULT_ARM, ArmSpec, MotorSpec
from halfstep.protocol.replies import OK, format_reply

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


@settings(max_examples=200, deadline=None)
@given(_case())
def test_simulate_answers_what_serve_answers(
    case: tuple[ArmSpec, int, int, int | None, list[tuple[int, str]]],
) -> None:
    arm, rate, lead, budget, gaps = case
    script: list[ScriptLine] = []
    now = 0
    for number, (gap, text) in enumerate(gaps, 1):
        now += gap
        script.append(ScriptLine(number, now, text))
    script.append(ScriptLine(len(script) + 1, now + 50 * MS, "I!!"))
    script.append(ScriptLine(len(script) + 1, now + 50 * MS, "STATUS"))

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
