"""Ramps, soft limits, positions and STATUS together (decisions.md 8 and 9)
under the chain rules of sections 3 to 5, checked against the robot's plan.

A ``Drive`` (tests/engine/test_ramps_chain.py) keeps every plan change the
session hands out; the steps a driver makes are the runs' steps, cuts and
halts applied. For random scripts on arms with ramps on some motors and soft
limits on some (always, or once ``HOME HERE`` is sent), with ``C!!``,
``HOME HERE``, ``STATUS``, ``R!!`` and STOP ALL among the lines:

- ``I!!`` and the ``STATUS`` counters are the plan's steps since the last ``C!!``;
- the ``STATUS`` positions are the plan's steps plus what ``HOME HERE`` set
  (``C!!`` never moves them);
- wherever the plan takes a motor, its position never leaves its limits
  while they hold;
- a motor is ``moving`` in ``STATUS`` exactly when the plan has a step of
  it still due;
- a stop (STOP ALL, a cancel, a merge of ``N``) at any instant rests each
  ramped motor on the first whole half-step at or beyond ``u + v**2 / 2A``
  from the state its motion is in then, whatever came before.

And the step-rate limit only ever refuses: a script played with it gives
the same replies and the same plan as the script without the lines it
refused ``too fast``, played with none.
"""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from halfstep.engine import Session, ramp
from halfstep.engine.plan import PlanChange
from halfstep.protocol.arm import ArmSpec
from halfstep.protocol.model import Motor
from rigs.arms import limited_arm
from rigs.lines import chain_line

from . import MS, S
from .test_ramps_chain import Drive

_Bounds = tuple[int | None, int | None]


_VALUES = st.sampled_from(["0", "1", "7", "40", "300", "900", "0.5", "0.02", "0.3", "2"])


_LINES = chain_line(
    values=_VALUES,
    periods=("1", "1", "2", "1.5"),
    actions="CAAM",
    words=("C!!", "C!W!A,N,H,0,1", "HOME HERE", "HOME HERE 0,1", "STATUS", "R!!", "I!!"),
    one_word_in=7,
)


_ACCELS = st.lists(st.sampled_from([None, 2000, 50_000, 10**6]), min_size=6, max_size=6)
_BOUNDS = st.lists(
    st.sampled_from([(None, None), (-300, 400), (0, 1000), (-50, None), (None, 5)]),
    min_size=6,
    max_size=6,
)
_ALWAYS = st.lists(st.booleans(), min_size=6, max_size=6)


@st.composite
def _arms(draw: st.DrawFn) -> ArmSpec:
    """Ramps on some motors, soft limits on some (always, or once homed)."""
    return limited_arm(draw(_ACCELS), draw(_BOUNDS), draw(_ALWAYS))


_GAPS = st.sampled_from([0, 0, 3 * MS, 30 * MS, 300 * MS, S])
_SCRIPTS = st.lists(st.tuples(_GAPS, _LINES), max_size=12)


class _Positions:
    """What ``HOME HERE`` set: each motor's position minus the plan's steps."""

    def __init__(self, drive: Drive) -> None:
        self.drive = drive
        self.offset = [0] * 6
        self.homed = [False] * 6
        # Per motor: (instant, offset from then), in order.
        self.history: list[list[tuple[int, int]]] = [[(0, 0)] for _ in range(6)]

    def home_here(self, motors: list[int], t_ns: int) -> None:
        for motor in motors:
            spec = self.drive.session.arm.motors[motor]
            self.offset[motor] = spec.home_position - self.drive.made(motor, t_ns)
            self.homed[motor] = True
            self.history[motor].append((t_ns, self.offset[motor]))

    def at(self, motor: int, t_ns: int) -> int:
        return self.drive.made(motor, t_ns) + self.offset[motor]


def _fields(text: str) -> dict[str, str]:
    assert text.startswith("OK "), text
    return dict(field.split("=", 1) for field in text[3:].split(" "))


def _check_status(drive: Drive, where: _Positions, at_ns: int) -> None:
    """``STATUS`` arriving at ``at_ns``: it tells the instant one lead later."""
    fields = _fields(drive.line("STATUS", at_ns))
    t_ns = at_ns + drive.lead_ns
    for motor in range(6):
        assert int(fields[f"{motor}.counter"]) == drive.plan_counter(motor, t_ns), (motor, fields)
        assert int(fields[f"{motor}.position"]) == where.at(motor, t_ns), (motor, fields)
        assert fields[f"{motor}.homed"] == ("true" if where.homed[motor] else "false")
        due = any(
            run.motor == motor
            and (kept := drive.kept[run_id]) != 0
            and (kept is None or run.step_ns(kept) > t_ns)
            for run_id, run in drive.runs.items()
        )
        assert fields[f"{motor}.moving"] == ("true" if due else "false"), (motor, t_ns)


def _check_limits(drive: Drive, where: _Positions) -> None:
    """Every position the plan's runs pass through, while the limits hold."""
    arm = drive.session.arm
    for motor in range(6):
        spec = arm.motors[motor]
        low, high = spec.min, spec.max
        if low is None and high is None:
            continue
        runs = sorted(
            (run for run in drive.runs.values() if run.motor == motor), key=lambda r: r.run_id
        )
        homes = where.history[motor]
        for run in runs:
            kept = drive.kept[run.run_id]
            if kept == 0:
                continue
            assert kept is not None, "a run with no end is never left uncut at the end"
            # A run starts and ends inside one stretch of a HOME HERE offset
            # (HOME HERE is refused while the motor moves).
            first, last = run.step_ns(1), run.step_ns(kept)
            offset = [o for t, o in homes if t <= first][-1]
            holds = spec.limits_always or any(t <= first for t, _ in homes[1:])
            if not holds:
                continue
            # A HOME HERE at the instant of the run's last step comes after it
            # (the step due at a line's instant is made first: ``made``).
            assert [o for t, o in homes if t < last][-1] == offset
            # A run is monotonic: its far points are its ends.
            for t in (first, last):
                position = drive.made(motor, t) + offset
                assert low is None or position >= low, (motor, position, low, run)
                assert high is None or position <= high, (motor, position, high, run)


@settings(max_examples=120, deadline=None)
@given(_arms(), _SCRIPTS, st.sampled_from([0, 3 * MS]))
def test_counters_positions_and_limits_follow_the_plan(
    arm: ArmSpec, script: list[tuple[int, str]], lead_ns: int
) -> None:
    drive = Drive(arm, lead_ns)
    where = _Positions(drive)
    now = 0
    for gap, text in script:
        now += gap
        if text == "STATUS":
            _check_status(drive, where, now)
            continue
        reply = drive.line(text, now)
        if text.startswith("HOME HERE") and reply == "OK":
            motors = [int(m) for m in text[10:].split(",")] if text[10:] else list(range(6))
            where.home_here(motors, now + drive.lead_ns)
        if text == "I!!":
            at = now + drive.lead_ns
            assert reply == "OK " + " ".join(f"{m}:{drive.plan_counter(m, at)}" for m in range(6))
    for t in (now, now + 300 * MS, now + 60 * S):
        _check_status(drive, where, t)
    # Stop whatever never ends by itself, then let it come to rest.
    drive.line("C!W!A,N,H,0,1", now + 60 * S)
    _check_status(drive, where, now + 120 * S)
    _check_limits(drive, where)


class _Limited(Drive):
    """A ``Drive`` whose robot declares a step rate it keeps up with."""

    def __init__(self, arm: ArmSpec, max_step_rate: int | None) -> None:
        super().__init__(arm)
        self.session = Session(arm, 0, robot=True, max_step_rate=max_step_rate)


def _replies(
    arm: ArmSpec, script: list[tuple[int, str]], limit: int | None, end_ns: int
) -> tuple[list[str], list[PlanChange]]:
    """Each line's reply at its instant (``script``'s times are absolute), then
    ``STATUS`` at ``end_ns``; and every plan change, in order."""
    drive = _Limited(arm, limit)
    replies = [drive.line(text, t_ns) for t_ns, text in script]
    replies.append(drive.line("STATUS", end_ns))
    return replies, drive.order


@settings(max_examples=60, deadline=None)
@given(_arms(), _SCRIPTS)
def test_the_rate_limit_only_refuses(arm: ArmSpec, script: list[tuple[int, str]]) -> None:
    timed = []
    now = 0
    for gap, text in script:
        now += gap
        timed.append((now, text))
    end = now + 60 * S
    limited, limited_changes = _replies(arm, timed, 2_500, end)
    too_fast = {i for i, r in enumerate(limited[:-1]) if r.startswith("ERR too fast")}
    # A refused line changes nothing: without it, and with no limit, all the same.
    rest = [line for i, line in enumerate(timed) if i not in too_fast]
    free, free_changes = _replies(arm, rest, None, end)
    assert [r for i, r in enumerate(limited) if i not in too_fast] == free
    assert limited_changes == free_changes


_STOPS = st.sampled_from(["C!W!A,N,H,0,1", "C!N!A,N,U,0,1", "M!W!A,N,U,0,1", "C!W!5,N,H,0,1"])


@settings(max_examples=100, deadline=None)
@given(_arms(), _SCRIPTS, st.integers(0, 3 * S), _STOPS)
def test_a_stop_at_any_instant_rests_each_motor_where_its_motion_says(
    arm: ArmSpec, script: list[tuple[int, str]], wait: int, stop: str
) -> None:
    """decisions.md 8: whatever the chain did before (merges either way,
    ``N`` sets, moves cut at a limit, a slow-down under way), a stop at ``t``
    brings a ramped motor at ``u`` past its last half-step, going at ``v``,
    to rest on the first whole half-step at or beyond ``u + v**2 / 2A``; a
    motor without ramps stops dead on the steps due by ``t``."""
    drive = Drive(arm)
    now = 0
    for gap, text in script:
        now += gap
        drive.line(text, now)
    t = now + wait
    drive.run_to(t)
    assert drive.session.advance(t)
    engine = drive.session.engine
    counters = engine.counters()
    expected = list(counters)
    for motor in range(6):
        accel = arm.motors[motor].accel
        motion = engine.motion(Motor(motor))
        if accel is None or not motion or motion[0].t0 > t:
            continue
        first = motion[0]
        u = first.position_at(t) - first.steps_by(t)
        v = first.speed_at(t)
        reach = u + v * v / (2 * ramp.accel_per_ns2(accel))
        expected[motor] += first.direction * -(-reach.numerator // reach.denominator)
    assert drive.line(stop, t) == "OK"
    assert drive.counters(t + 120 * S) == tuple(expected)
    assert all(drive.plan_counter(m, t + 120 * S) == expected[m] for m in range(6))
