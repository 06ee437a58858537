"""Text to commands: the grammar of docs/protocol.md, sections 1-2.

How this works: a line that is well formed takes a fast path, one compiled
regular expression per instruction, so the common case costs little more than
splitting the line. Only when a piece does not match does the slow path walk
its fields to find the first offending character and say what is wrong there.
Either way the result is a ``Command`` or one ``ProtocolError`` with a 1-based
column; no other exception escapes, whatever the text.

Numbers are checked by the grammar first and only then read as exact
``Decimal``; no host float parser decides what is valid (``float`` is used once
a value is known to be valid, as a cheap upper bound before exact arithmetic).
"""

from __future__ import annotations

import re
from decimal import Decimal
from fractions import Fraction
from typing import TypeVar

from halfstep.errors import ProtocolError
from halfstep.protocol.arm import DEFAULT_ARM, MAX_NS, ArmSpec, MotorSpec, seconds_to_ns
from halfstep.protocol.model import (
    ALL_MOTORS,
    MOTORS,
    Action,
    ChainModifier,
    Command,
    Instruction,
    InstructionSet,
    Motor,
    MotorSelector,
    Rotation,
    SpecialAction,
    SpecialKind,
    Unit,
    WaitMode,
)

# A command line is at most this many bytes before its newline (section 1):
# enough for any sensible set, small enough to bound per-client memory.
MAX_LINE_BYTES = 4096
# The one message for an over-long line, wherever it is found (the wire's line
# reader, check, simulate): the line as a whole is at fault, so no column.
OVERLONG_MESSAGE = f"line is longer than {MAX_LINE_BYTES} bytes; it was discarded up to its newline"

_NUMBER = r"(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)"
_INSTRUCTION = re.compile(rf"([0-5A]),([LRNI]),([HDSU]),({_NUMBER}),({_NUMBER})")
_NOT_PRINTABLE = re.compile(r"[^\x21-\x7e]")

_MOTORS: dict[str, MotorSelector] = {m.char: m for m in Motor}
_MOTORS["A"] = ALL_MOTORS
_ROTATIONS = {r.value: r for r in Rotation}
_UNITS = {u.value: u for u in Unit}
_ACTIONS = {a.value: a for a in Action}
_WAIT_MODES = {w.value: w for w in WaitMode}
_SPECIALS = {f"{k.value}!!": SpecialAction(k) for k in SpecialKind}
# The motors an instruction drives, by its motor letter.
_DRIVES: dict[str, tuple[Motor, ...]] = {m.char: (m,) for m in Motor}
_DRIVES["A"] = MOTORS

# Enum members the fast path tests, bound once: in Python 3.11 each
# ``Unit.SECONDS`` is a descriptor call, and a parse made a dozen of them.
_CANCEL = Action.CANCEL
_WAIT = WaitMode.WAIT
_INITIAL = Rotation.INITIAL
_STOP = Rotation.STOP
_DEGREES = Unit.DEGREES
_SECONDS = Unit.SECONDS
_UNLIMITED = Unit.UNLIMITED

# Field name, allowed letters, for messages.
_FIELDS = ("motor", "rotation", "unit", "value", "period")
_CHOICES = {
    "motor": "0, 1, 2, 3, 4, 5, A",
    "rotation": "L, R, N, I",
    "unit": "H, D, S, U",
    "action": "C, A, M",
    "wait mode": "W, N, D",
    "special action": "I, C, R",
}
_ENUM_TABLES: dict[str, dict[str, object]] = {
    "motor": dict(_MOTORS),
    "rotation": dict(_ROTATIONS),
    "unit": dict(_UNITS),
}

# Small cache of number texts already read: frontends repeat the same few
# values endlessly. Bounded; cleared wholesale when full.
_DECIMAL_CACHE: dict[str, Decimal] = {}
_DECIMAL_CACHE_SIZE = 1024


def _decimal(text: str) -> Decimal:
    value = _DECIMAL_CACHE.get(text)
    if value is None:
        value = Decimal(text)
        if len(_DECIMAL_CACHE) < _DECIMAL_CACHE_SIZE:
            _DECIMAL_CACHE[text] = value
        else:
            _DECIMAL_CACHE.clear()
    return value


# Frontends also send the same lines and instructions over and over, so what
# a line or an instruction turned out to be is remembered, per arm (the arm
# decides validity), from the second time its text is parsed. Only successes
# are kept: a line in error is parsed again and reported exactly as the first
# time. Commands are immutable, so sharing them is safe. Each cache is bounded
# and cleared wholesale when full; a size of 0 turns it off (bench/parse.py
# does, to measure the cold cost).
_LINE_CACHE_SIZE = 1024
_LINE_CACHE_MAX_LEN = 256  # longer lines are rare: not worth their memory
_INSTRUCTION_CACHE_SIZE = 1024
_MAX_ARMS = 16


class _ArmCache:
    """What parsing has learnt for one arm, and that arm's numbers as floats."""

    __slots__ = (
        "arm",
        "has_degrees",
        "instructions",
        "instructions_seen",
        "interval_ns",
        "lines",
        "lines_seen",
        "scale",
    )

    def __init__(self, arm: ArmSpec) -> None:
        self.arm = arm  # held, so no other arm can take its id while cached
        self.lines: dict[str, ChainModifier] = {}
        self.instructions: dict[str, Instruction] = {}
        # Texts parsed once: only a text seen again is worth keeping a command
        # for. A set of strings costs the garbage collector nothing; commands
        # kept for lines that never come back would (it showed in bench/parse).
        self.lines_seen: set[str] = set()
        self.instructions_seen: set[str] = set()
        self.interval_ns = tuple(float(m.interval_ns_exact) for m in arm.motors)
        self.scale = tuple(float(m.halfsteps_per_degree) for m in arm.motors)
        self.has_degrees = tuple(m.has_degrees for m in arm.motors)


# Keyed by id(arm): hashing an ArmSpec would cost more than a parse. An entry
# holds its arm, so the id cannot be reused while the entry exists.
_ARM_CACHE: dict[int, _ArmCache] = {}


def _new_arm_cache(arm: ArmSpec) -> _ArmCache:
    if len(_ARM_CACHE) >= _MAX_ARMS:
        _ARM_CACHE.clear()
    cache = _ARM_CACHE[id(arm)] = _ArmCache(arm)
    return cache


_T = TypeVar("_T")


def _keep(known: dict[str, _T], seen: set[str], text: str, value: _T, size: int) -> None:
    """Remember ``value`` for ``text`` if ``text`` was parsed before; else note it."""
    if text in seen:
        if len(known) < size:
            known[text] = value
        else:
            known.clear()
    elif len(seen) < size:
        seen.add(text)
    else:
        seen.clear()


def parse(line: str, arm: ArmSpec = DEFAULT_ARM) -> Command:
    """Read one command line (without its newline).

    ``arm`` decides which motors accept unit ``D`` and how large a value may
    be (section 2). Raises ``ProtocolError`` for anything that is not a valid
    command, and nothing else.
    """
    special = _SPECIALS.get(line)
    if special is not None:
        return special
    cache = _ARM_CACHE.get(id(arm)) or _new_arm_cache(arm)  # an _ArmCache is never falsy
    lines = cache.lines
    command = lines.get(line)
    if command is None:
        command = _parse_modifier(line, cache)
        if len(line) <= _LINE_CACHE_MAX_LEN:
            _keep(lines, cache.lines_seen, line, command, _LINE_CACHE_SIZE)
    return command


def _parse_modifier(line: str, cache: _ArmCache) -> ChainModifier:
    """``parse`` for any line that is not a special action."""
    if len(line) > MAX_LINE_BYTES:
        raise ProtocolError(OVERLONG_MESSAGE)
    # Printable ASCII but for the space is 0x21-0x7E (str.isprintable allows 0x20).
    if not (line.isascii() and line.isprintable()) or " " in line:
        _reject_unprintable(line, cache)
    if not line:
        raise ProtocolError("empty command", 1)

    bang = line.find("!")
    # A comma before the first '!' means there is no prefix: a bare set with a
    # stray '!', which the set's own fields then report at the right column.
    if bang == -1 or line.find(",", 0, bang) != -1:
        return ChainModifier(_CANCEL, _WAIT, _parse_set(line, 0, cache))
    action, wait_mode, body = _parse_prefix(line, bang)
    return ChainModifier(action, wait_mode, _parse_set(line, body, cache))


def _reject_unprintable(line: str, cache: _ArmCache) -> None:
    """Raise for a line with a byte outside printable ASCII, at the leftmost fault.

    A fault in the whole fields before the bad byte's own field comes first;
    only then the bad byte itself.
    """
    bad = _NOT_PRINTABLE.search(line)
    assert bad is not None
    # Where the field holding the bad byte begins (just after a separator).
    start = max(line.rfind(separator, 0, bad.start()) for separator in ",|!") + 1
    # 'I!' and 'R!' begin a special action: their fault, if any, is what follows.
    if start and line[:start] not in ("I!", "R!"):
        try:
            parse(line[:start], cache.arm)
        except ProtocolError as error:
            if error.column is not None and error.column <= start:
                raise
    raise ProtocolError(
        f"{_describe_char(bad.group())} is not allowed: commands are printable ASCII only",
        bad.start() + 1,
    )


def _describe_char(char: str) -> str:
    code = ord(char)
    if char == " ":
        return "a space"
    if char == "\t":
        return "a tab"
    if code < 0x100:
        return f"byte 0x{code:02X}"
    return f"character U+{code:04X}"


def _quote(text: str) -> str:
    """``repr`` of user text, cut short so a message stays one readable line."""
    if len(text) > 24:
        return repr(text[:20]) + "..."
    return repr(text)


def _choice_error(what: str, text: str, column: int) -> ProtocolError:
    if not text:
        return ProtocolError(f"{what} is missing; expected one of {_CHOICES[what]}", column)
    choices = _CHOICES[what].split(", ")
    if len(text) > 1 and text[0] in choices:
        # A valid letter with more after it: the first offending character is
        # the second one.
        separator = "!" if what in ("action", "wait mode") else ","
        return ProtocolError(
            f"expected {separator!r} after the {what} {text[0]!r}, got {text[1]!r}", column + 1
        )
    hint = ""
    if text.upper() != text and text.upper() in choices:
        hint = " (letters are upper case only)"
    elif what == "action" and text in ("I", "R"):
        hint = f" (the special action is written '{text}!!')"
    return ProtocolError(
        f"{what} must be one of {_CHOICES[what]}, got {_quote(text)}{hint}", column
    )


def _parse_prefix(line: str, bang: int) -> tuple[Action, WaitMode, int]:
    """Read ``action!waitMode!``; return them and where the set begins."""
    second = line.find("!", bang + 1)
    if bang == 1 and second == 2:
        # Shaped like a special action: 'X!!', maybe with something after it.
        if line[0] in "ICR":
            raise ProtocolError(
                f"a special action is exactly '{line[:3]}'; nothing may follow it", 4
            )
        if len(line) == 3:
            raise _choice_error("special action", line[0], 1)
    action = _ACTIONS.get(line[:bang])
    if action is None:
        raise _choice_error("action", line[:bang], 1)
    if second == -1:
        if line[bang + 1 : bang + 2] in _WAIT_MODES:
            got = f"got {line[bang + 2]!r}" if bang + 2 < len(line) else "the line ends"
            raise ProtocolError(
                f"expected '!' after the wait mode {line[bang + 1]!r}, {got}", bang + 3
            )
        raise ProtocolError(
            "expected a wait mode and '!' after the action: "
            "action and wait mode come together or not at all (e.g. 'C!W!')",
            bang + 2,
        )
    if second == bang + 1:
        raise _choice_error("wait mode", "", bang + 2)
    wait_mode = _WAIT_MODES.get(line[bang + 1 : second])
    if wait_mode is None:
        raise _choice_error("wait mode", line[bang + 1 : second], bang + 2)
    # A '!' further on is reported by the set's fields, after any earlier fault.
    return action, wait_mode, second + 1


def _parse_set(line: str, pos: int, cache: _ArmCache) -> InstructionSet:
    end_of_line = len(line)
    if pos == end_of_line:
        raise ProtocolError("the instruction set is empty", pos + 1)
    instructions: list[Instruction] = []
    seen: set[Motor] = set()
    known = cache.instructions
    while True:
        bar = line.find("|", pos)
        end = end_of_line if bar == -1 else bar
        text = line[pos:end]
        instruction = known.get(text)
        if instruction is not None:
            # Valid on its own already; only its place in this set is left to check.
            if instructions:
                _place(instruction.motor, text[0], instructions, seen, pos + 1)
            else:
                seen.update(_DRIVES[text[0]])
        else:
            match = _INSTRUCTION.fullmatch(line, pos, end)
            if match is None:
                _diagnose(line, pos, end, before=instructions, seen=seen, cache=cache)
            instruction = _instruction(match, instructions, seen, cache)  # type: ignore[arg-type]
            _keep(known, cache.instructions_seen, text, instruction, _INSTRUCTION_CACHE_SIZE)
        instructions.append(instruction)
        if bar == -1:
            return InstructionSet(tuple(instructions))
        pos = bar + 1


def _place(
    motor: MotorSelector, motor_text: str, before: list[Instruction], seen: set[Motor], column: int
) -> tuple[Motor, ...]:
    """Check that ``motor`` may join the set so far; return the motors it drives."""
    if motor is ALL_MOTORS:
        if before:
            raise ProtocolError(
                "motor A means every motor, so it must be the only instruction in its set",
                column,
            )
        motors: tuple[Motor, ...] = MOTORS
    else:
        assert isinstance(motor, Motor)
        if before and before[0].motor is ALL_MOTORS:
            raise ProtocolError(
                "motor A already gives every motor an instruction in this set", column
            )
        if motor in seen:
            raise ProtocolError(
                f"motor {motor_text} already has an instruction in this set", column
            )
        motors = (motor,)
    seen.update(motors)
    return motors


def _instruction(
    match: re.Match[str], before: list[Instruction], seen: set[Motor], cache: _ArmCache
) -> Instruction:
    """The fast path's instruction: its five fields are well formed.

    The checks go in column order (unit, value, period), so the error a line
    gets is the leftmost one, as on the slow path.
    """
    motor_text, rotation_text, unit_text, value_text, period_text = match.groups()
    motor = _MOTORS[motor_text]
    if before:
        motors = _place(motor, motor_text, before, seen, match.start(1) + 1)
    else:  # the first instruction of a set always has its place
        motors = _DRIVES[motor_text]
        seen.update(motors)
    rotation = _ROTATIONS[rotation_text]
    unit = _UNITS[unit_text]
    if rotation is _INITIAL or unit is _DEGREES:
        _check_unit(
            rotation, unit, motors, unit_text=unit_text, column=match.start(3) + 1, cache=cache
        )
    # A cached 0 is falsy and takes the call: the same value, a little later.
    value = _DECIMAL_CACHE.get(value_text) or _decimal(value_text)
    period = _DECIMAL_CACHE.get(period_text) or _decimal(period_text)
    # The float estimate, with this arm's floats: when it finds every motor
    # far from the limit, so would the exact checks.
    approx_value = float(value_text)
    approx_period = float(period_text)
    for m in motors:
        if not _surely_fits(
            unit, approx_value, approx_period, cache.interval_ns[m], cache.scale[m]
        ):
            break
    else:
        if unit is _UNLIMITED and value != 0:
            raise _u_needs_zero(value_text, match.start(4) + 1)
        if period < 1:
            raise _period_below_one(period_text, match.start(5) + 1)
        return Instruction(motor, rotation, unit, value, period)
    _check_value(
        rotation, unit, motors, value, value_text=value_text, column=match.start(4) + 1, cache=cache
    )
    _check_period(
        rotation,
        unit,
        motors,
        value_field=(value, value_text, match.start(4) + 1),
        period_field=(period, period_text, match.start(5) + 1),
        cache=cache,
    )
    return Instruction(motor, rotation, unit, value, period)


def _check_unit(
    rotation: Rotation,
    unit: Unit,
    motors: tuple[Motor, ...],
    *,
    unit_text: str,
    column: int,
    cache: _ArmCache,
) -> None:
    if rotation is _INITIAL and unit is not _UNLIMITED:
        raise ProtocolError(f"unit must be U when rotation is I, got {_quote(unit_text)}", column)
    if unit is _DEGREES:
        for m in motors:
            if not cache.has_degrees[m]:
                raise ProtocolError(
                    f"unit D needs a degree scale, and motor {m.value} ({cache.arm[m].name}) "
                    "has none: use H, or set halfsteps_per_degree in the configuration",
                    column,
                )


def _u_needs_zero(value_text: str, column: int) -> ProtocolError:
    return ProtocolError(f"value must be 0 when unit is U, got {_quote(value_text)}", column)


def _period_below_one(period_text: str, column: int) -> ProtocolError:
    return ProtocolError(f"period must be at least 1, got {_quote(period_text)}", column)


def _value_too_large(value_text: str, column: int) -> ProtocolError:
    return ProtocolError(
        f"value {_quote(value_text)} is too large: the instruction would last more than "
        "2^63-1 ns (about 292 years)",
        column,
    )


def _check_value(
    rotation: Rotation,
    unit: Unit,
    motors: tuple[Motor, ...],
    value: Decimal,
    *,
    value_text: str,
    column: int,
    cache: _ArmCache,
) -> None:
    """The value's own rules: 0 with U; not too large even at period 1."""
    if unit is _UNLIMITED:
        if value != 0:
            raise _u_needs_zero(value_text, column)
        return
    for m in motors:
        if _lasts_too_long(cache.arm[m], rotation, unit, value, Decimal(1)):
            raise _value_too_large(value_text, column)


def _check_period(
    rotation: Rotation,
    unit: Unit,
    motors: tuple[Motor, ...],
    *,
    value_field: tuple[Decimal, str, int],
    period_field: tuple[Decimal, str, int],
    cache: _ArmCache,
) -> None:
    """The period's rules: at least 1; an interval, and a duration, that fit."""
    value, value_text, value_column = value_field
    period, period_text, column = period_field
    if period < 1:
        raise _period_below_one(period_text, column)
    for m in motors:
        spec = cache.arm[m]
        if float(spec.interval_ns_exact) * float(period) > _SAFE_NS and (
            spec.interval_ns(period) > MAX_NS
        ):
            raise ProtocolError(
                f"period {_quote(period_text)} is too large: one half-step of motor "
                f"{m.value} would take more than 2^63-1 ns",
                column,
            )
        if _lasts_too_long(spec, rotation, unit, value, period):
            # Value and period together: the value comes first on the line.
            raise _value_too_large(value_text, value_column)


# Below this, a float estimate is trusted to be far from the limit.
_SAFE_NS = MAX_NS / 4


def _surely_fits(
    unit: Unit, approx_value: float, approx_period: float, interval_ns: float, scale: float
) -> bool:
    """True when a float estimate finds the instruction far from every limit."""
    approx_interval = interval_ns * approx_period
    if not approx_interval <= _SAFE_NS:
        return False
    if unit is _UNLIMITED:
        return True
    if unit is _SECONDS:
        return approx_value * 1e9 <= _SAFE_NS
    if unit is not _DEGREES:
        scale = 1.0
    return (approx_value * scale + 1) * approx_interval <= _SAFE_NS


def _lasts_too_long(
    spec: MotorSpec, rotation: Rotation, unit: Unit, value: Decimal, period: Decimal
) -> bool:
    """Would the instruction last more than MAX_NS at ``period`` (section 2)?

    Floats give a cheap estimate; only near the limit is exact arithmetic done.
    For L and R the count is bounded by floor(steps) + 1, whatever the carry.
    """
    if unit is _UNLIMITED:
        return False
    if unit is _SECONDS:
        return float(value) * 1e9 > _SAFE_NS and seconds_to_ns(value) > MAX_NS
    scale = spec.halfsteps_per_degree if unit is _DEGREES else 1
    approx_interval = float(spec.interval_ns_exact) * float(period)
    if (float(value) * float(scale) + 1) * approx_interval <= _SAFE_NS:
        return False
    steps = Fraction(value) * scale
    count = round(steps) if rotation is _STOP else int(steps) + 1
    return count * spec.interval_ns(period) > MAX_NS


def _diagnose(
    line: str, pos: int, end: int, *, before: list[Instruction], seen: set[Motor], cache: _ArmCache
) -> None:
    """Raise the error for the malformed instruction ``line[pos:end]``.

    Fields are read left to right and each rule is checked as soon as the
    fields it needs are read, so the error is at the leftmost fault.
    """
    if pos == end:
        raise ProtocolError(
            "an instruction is missing here: instructions are separated by a single '|'",
            pos + 1,
        )
    fields = line[pos:end].split(",")
    columns = []
    column = pos + 1
    for text in fields:
        columns.append(column)
        column += len(text) + 1
    motors: tuple[Motor, ...] = ()
    rotation = _INITIAL
    unit = _UNLIMITED
    value = Decimal(0)
    for index, text in enumerate(fields[:5]):
        _check_field(_FIELDS[index], text, columns[index])
        if index == 0:
            motor = _MOTORS[text]
            motors = _place(motor, text, before, seen, columns[0]) if before else _DRIVES[text]
        elif index == 1:
            rotation = _ROTATIONS[text]
        elif index == 2:
            unit = _UNITS[text]
            _check_unit(rotation, unit, motors, unit_text=text, column=columns[2], cache=cache)
        elif index == 3:
            value = Decimal(text)
            _check_value(
                rotation, unit, motors, value, value_text=text, column=columns[3], cache=cache
            )
        else:
            value_field = (value, fields[3], columns[3])
            period_field = (Decimal(text), text, columns[4])
            _check_period(
                rotation,
                unit,
                motors,
                value_field=value_field,
                period_field=period_field,
                cache=cache,
            )
    if len(fields) < 5:
        raise ProtocolError(
            f"an instruction has 5 fields (motor,rotation,unit,value,period), got {len(fields)}",
            end + 1,
        )
    raise ProtocolError(
        "unexpected ',': an instruction has exactly 5 fields (motor,rotation,unit,value,period)",
        columns[5] - 1,
    )


def _check_field(name: str, text: str, column: int) -> None:
    if name in _ENUM_TABLES:
        if text not in _ENUM_TABLES[name]:
            raise _choice_error(name, text, column)
        return
    offset = _number_fault(text)
    if offset is None:
        return
    if not text:
        raise ProtocolError(f"{name} is missing; expected a decimal number", column)
    bad = text[offset]
    if bad in "+-":
        why = f"{name} takes no sign, got {_quote(text)}"
    elif bad == "!":
        why = "unexpected '!': the instruction set has none"
    elif text == ".":
        why = f"{name} '.' has no digits"
    else:
        why = (
            f"{name} must be a plain decimal number (digits and at most one '.'), "
            f"got {_quote(text)}"
        )
    raise ProtocolError(why, column + offset)


def _number_fault(text: str) -> int | None:
    """Offset of the first character that keeps ``text`` from being a number."""
    if not text:
        return 0
    dot_seen = False
    for offset, char in enumerate(text):
        if char == ".":
            if dot_seen:
                return offset
            dot_seen = True
        elif not "0" <= char <= "9":
            return offset
    if text == ".":
        return 0
    return None
