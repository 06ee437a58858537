"""Text to commands: the grammar of docs/protocol.md, sections 1-2.

How this works. A ``Parser`` reads lines for one arm (the arm decides which
motors take unit ``D`` and how large a value may be). Each instruction of a
line takes the fast path when one compiled regular expression finds its five
fields well formed; only when it does not does the slow path (``_diagnose``)
walk the fields to find the first offending character. Both paths then apply
the same rules, in column order (``_place``, ``_check_unit``, ``_check_value``,
``_check_period``), so an error is always the leftmost fault and reads the
same whichever path found it (the usual move, in H, S or U far from the
limit, passes them at once by their first estimates). The result is a
``Command`` or one ``ProtocolError`` with a 1-based column; nothing else
escapes, whatever the text.

The rules read the fields as the line writes them (unit ``"U"``, rotation
``"I"``), as docs/protocol.md states them; the typed ``Instruction`` is built
from the same letters once every rule has passed.

Frontends send the same lines over and over, so a ``Parser`` remembers what
each valid line turned out to be, from the second time it is read: one bounded
cache, cleared wholesale when full. A line read once is only noted, in a set of
strings, which the garbage collector does not trace; commands kept for lines
that never come back would make it run often (docs/performance.md, section 1).
A line in error is never kept, so it is read and reported afresh each time.
Commands are immutable, so sharing them is safe.

Numbers are checked by the grammar first and only then read as exact
``Decimal``; no host float parser decides what is valid (``float`` is used once
a value is known to be valid, as a cheap estimate before exact arithmetic).
"""

from __future__ import annotations

import re
from decimal import Decimal
from fractions import Fraction
from typing import NoReturn

from halfstep.errors import ProtocolError
from halfstep.protocol.arm import DEFAULT_ARM, MAX_NS, ArmSpec, seconds_to_ns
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

__all__ = ["MAX_LINE_BYTES", "OVERLONG_MESSAGE", "Parser", "parse"]

# A command line is at most this many bytes before its newline (section 1):
# enough for any sensible set, small enough to bound per-client memory.
MAX_LINE_BYTES = 4096
# The one message for an over-long line, wherever it is found (the wire's line
# reader, check, simulate): the line as a whole is at fault, so no column.
OVERLONG_MESSAGE = f"line is longer than {MAX_LINE_BYTES} bytes; it was discarded up to its newline"

# Lines a Parser remembers: 1,024 commands of at most 256 characters each come
# to about 2 MB. Longer lines are rare and not worth their memory.
CACHE_SIZE = 1024
_CACHE_MAX_LEN = 256

_NUMBER = r"(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)"
_INSTRUCTION = re.compile(rf"([0-5A]),([LRNI]),([HDSU]),({_NUMBER}),({_NUMBER})")
_NOT_PRINTABLE = re.compile(r"[^\x21-\x7e]")

# The letters of each field, and what they mean.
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
_LETTERS: dict[str, dict[str, object]] = {
    "motor": dict(_MOTORS),
    "rotation": dict(_ROTATIONS),
    "unit": dict(_UNITS),
}

# Below this, a float estimate is trusted to be far from the limit: its error
# is many orders of magnitude smaller than the factor of 4.
_SAFE_NS = MAX_NS / 4
_ONE = Decimal(1)


class Parser:
    """Reads command lines for one arm, remembering the valid lines it has read.

    ``Parser(arm).parse(line)``. ``cache_size`` bounds the lines remembered;
    0 remembers none (bench/parse.py uses it to measure the cold cost).
    """

    __slots__ = ("_cache_size", "_halfsteps_per_degree", "_interval_ns", "_lines", "_seen", "arm")

    def __init__(self, arm: ArmSpec = DEFAULT_ARM, *, cache_size: int = CACHE_SIZE) -> None:
        self.arm = arm
        self._cache_size = cache_size
        self._lines: dict[str, Command] = {}
        self._seen: set[str] = set()  # lines read once, valid: kept if they come back
        # The arm's numbers as floats, for the estimates of "too large".
        self._interval_ns = tuple(float(m.interval_ns_exact) for m in arm.motors)
        self._halfsteps_per_degree = tuple(float(m.halfsteps_per_degree) for m in arm.motors)

    def parse(self, line: str) -> Command:
        """Read one command line (without its newline).

        Raises ``ProtocolError`` for anything that is not a valid command, and
        nothing else.
        """
        command = self._lines.get(line)
        if command is None:
            command = self._read(line)
            self._remember(line, command)
        return command

    def _remember(self, line: str, command: Command) -> None:
        """Keep ``command`` if ``line`` was read before; else note ``line``."""
        if len(line) > _CACHE_MAX_LEN:
            return
        lines, seen = self._lines, self._seen
        if line not in seen:
            if len(seen) >= self._cache_size:
                seen.clear()
            if self._cache_size:
                seen.add(line)
        elif len(lines) < self._cache_size:
            lines[line] = command
        else:
            lines.clear()

    # -- a line -------------------------------------------------------------

    def _read(self, line: str) -> Command:
        special = _SPECIALS.get(line)
        if special is not None:
            return special
        if len(line) > MAX_LINE_BYTES:
            raise ProtocolError(OVERLONG_MESSAGE)
        # Printable ASCII but for the space is 0x21-0x7E (str.isprintable allows 0x20).
        if not (line.isascii() and line.isprintable()) or " " in line:
            self._reject_unprintable(line)
        if not line:
            raise ProtocolError("empty command", 1)
        bang = line.find("!")
        # A comma before the first '!' means there is no prefix: a bare set with a
        # stray '!', which the set's own fields then report at the right column.
        if bang == -1 or line.find(",", 0, bang) != -1:
            return ChainModifier(Action.CANCEL, WaitMode.WAIT, self._read_set(line, 0))
        action, wait_mode, body = _read_prefix(line, bang)
        return ChainModifier(action, wait_mode, self._read_set(line, body))

    def _reject_unprintable(self, line: str) -> NoReturn:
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
                self._read(line[:start])
            except ProtocolError as error:
                if error.column is not None and error.column <= start:
                    raise
        raise ProtocolError(
            f"{_describe_char(bad.group())} is not allowed: commands are printable ASCII only",
            bad.start() + 1,
        )

    def _read_set(self, line: str, pos: int) -> InstructionSet:
        end_of_line = len(line)
        if pos == end_of_line:
            raise ProtocolError("the instruction set is empty", pos + 1)
        before: list[Instruction] = []
        seen: set[Motor] = set()
        while True:
            bar = line.find("|", pos)
            end = end_of_line if bar == -1 else bar
            match = _INSTRUCTION.fullmatch(line, pos, end)
            if match is None:
                self._diagnose(line, pos, end, before, seen)
            before.append(self._instruction(match, pos, before, seen))
            if bar == -1:
                return InstructionSet(tuple(before))
            pos = bar + 1

    # -- an instruction: the fast path ---------------------------------------

    def _instruction(
        self, match: re.Match[str], pos: int, before: list[Instruction], seen: set[Motor]
    ) -> Instruction:
        """The instruction whose five fields ``match`` found well formed, at ``pos``."""
        motor, rotation, unit, value_text, period_text = match.groups()
        # Motor, rotation and unit are one letter each here.
        motors = _place(motor, before, seen, pos + 1)
        # Not in D, period 1 or more, lasting far less than the limit on every
        # motor: each rule below would pass (their first estimates).
        if (
            unit != "D"
            and (rotation != "I" or unit == "U")
            and period_text[0] not in "0."
            and self._surely_fits(unit, motors, value_text, float(period_text))
        ):
            value, period = Decimal(value_text), Decimal(period_text)
            return Instruction(_MOTORS[motor], _ROTATIONS[rotation], _UNITS[unit], value, period)
        self._check_unit(rotation, unit, motors, pos + 5)
        value = Decimal(value_text)
        self._check_value(rotation, unit, motors, value, value_text=value_text, column=pos + 7)
        period = Decimal(period_text)
        period_column = pos + 8 + len(value_text)
        self._check_period(
            rotation,
            unit,
            motors,
            (value, value_text, pos + 7),
            (period, period_text, period_column),
        )
        return Instruction(_MOTORS[motor], _ROTATIONS[rotation], _UNITS[unit], value, period)

    # -- the rules, in column order (both paths) ------------------------------

    def _check_unit(self, rotation: str, unit: str, motors: tuple[Motor, ...], column: int) -> None:
        if rotation == "I" and unit != "U":
            raise ProtocolError(f"unit must be U when rotation is I, got {_quote(unit)}", column)
        if unit == "D":
            for m in motors:
                spec = self.arm[m]
                if not spec.has_degrees:
                    raise ProtocolError(
                        f"unit D needs a degree scale, and motor {m.value} ({spec.name}) "
                        "has none: use H, or set halfsteps_per_degree in the configuration",
                        column,
                    )

    def _check_value(
        self,
        rotation: str,
        unit: str,
        motors: tuple[Motor, ...],
        value: Decimal,
        *,
        value_text: str,
        column: int,
    ) -> None:
        """The value's own rules: 0 with U; not too large even at period 1."""
        if unit == "U":
            if value:
                raise ProtocolError(
                    f"value must be 0 when unit is U, got {_quote(value_text)}", column
                )
            return
        approx_value = float(value_text)
        for m in motors:
            if self._lasts_too_long(m, rotation, unit, (value, approx_value), (_ONE, 1.0)):
                raise _value_too_large(value_text, column)

    def _check_period(
        self,
        rotation: str,
        unit: str,
        motors: tuple[Motor, ...],
        value_field: tuple[Decimal, str, int],
        period_field: tuple[Decimal, str, int],
    ) -> None:
        """The period's rules: at least 1; an interval, and a duration, that fit.

        Each field is (number, text, column).
        """
        value, value_text, value_column = value_field
        period, period_text, column = period_field
        if period < 1:
            raise ProtocolError(f"period must be at least 1, got {_quote(period_text)}", column)
        approx_value = float(value_text)
        approx_period = float(period_text)
        for m in motors:
            if self._interval_ns[m] * approx_period > _SAFE_NS and (
                self.arm[m].interval_ns(period) > MAX_NS
            ):
                raise ProtocolError(
                    f"period {_quote(period_text)} is too large: one half-step of motor "
                    f"{m.value} would take more than 2^63-1 ns",
                    column,
                )
            if self._lasts_too_long(
                m, rotation, unit, (value, approx_value), (period, approx_period)
            ):
                # Value and period together: the value comes first on the line.
                raise _value_too_large(value_text, value_column)

    def _surely_fits(
        self, unit: str, motors: tuple[Motor, ...], value_text: str, approx_period: float
    ) -> bool:
        """The value's and the period's rules, for unit H, S or U at a period of 1
        or more: ``True`` when each passes by its first estimate (the same floats)."""
        if unit == "H":
            count = float(value_text) + 1
        elif unit == "U" and value_text.strip("0."):
            return False  # not 0: the value's rule says so
        elif unit == "S" and float(value_text) * 1e9 > _SAFE_NS:
            return False
        else:
            count = 1.0  # the interval itself
        interval_ns = self._interval_ns
        return all(count * interval_ns[m] * approx_period <= _SAFE_NS for m in motors)

    def _lasts_too_long(
        self,
        m: Motor,
        rotation: str,
        unit: str,
        value: tuple[Decimal, float],
        period: tuple[Decimal, float],
    ) -> bool:
        """Would the instruction last more than MAX_NS on motor ``m`` (section 2)?

        ``value`` and ``period`` are each the number and its float. The floats
        give a cheap estimate; only near the limit is exact arithmetic done.
        For L and R the count is bounded by floor(steps) + 1, whatever the carry.
        """
        exact_value, approx_value = value
        exact_period, approx_period = period
        if unit == "U":
            return False
        if unit == "S":
            return approx_value * 1e9 > _SAFE_NS and seconds_to_ns(exact_value) > MAX_NS
        scale = self._halfsteps_per_degree[m] if unit == "D" else 1.0
        if (approx_value * scale + 1) * self._interval_ns[m] * approx_period <= _SAFE_NS:
            return False
        spec = self.arm[m]
        steps = Fraction(exact_value) * (spec.halfsteps_per_degree if unit == "D" else 1)
        count = round(steps) if rotation == "N" else int(steps) + 1
        return count * spec.interval_ns(exact_period) > MAX_NS

    # -- an instruction: the slow path ---------------------------------------

    def _diagnose(
        self, line: str, pos: int, end: int, before: list[Instruction], seen: set[Motor]
    ) -> NoReturn:
        """Raise the error for the malformed instruction ``line[pos:end]``.

        Fields are read left to right and each rule is checked as soon as the
        fields it needs are read, so the error is at the leftmost fault.
        """
        if pos == end:
            raise ProtocolError(
                "an instruction is missing here: instructions are separated by a single '|'",
                pos + 1,
            )
        fields = _split_fields(line, pos, end)
        self._check_fields(fields[:5], before, seen)
        raise _field_count_error(fields, end)

    def _check_fields(
        self, fields: list[tuple[str, int]], before: list[Instruction], seen: set[Motor]
    ) -> None:
        """Each field's own form, then the rules it completes; raise at the first fault."""
        motors: tuple[Motor, ...] = ()
        rotation = unit = value_text = ""
        value = _ONE
        value_column = 0
        for index, (text, column) in enumerate(fields):
            _check_form(_FIELDS[index], text, column)
            if index == 0:
                motors = _place(text, before, seen, column)
            elif index == 1:
                rotation = text
            elif index == 2:
                unit = text
                self._check_unit(rotation, unit, motors, column)
            elif index == 3:
                value, value_text, value_column = Decimal(text), text, column
                self._check_value(rotation, unit, motors, value, value_text=text, column=column)
            else:
                self._check_period(
                    rotation,
                    unit,
                    motors,
                    (value, value_text, value_column),
                    (Decimal(text), text, column),
                )


def _place(
    motor: str, before: list[Instruction], seen: set[Motor], column: int
) -> tuple[Motor, ...]:
    """Check that ``motor`` may join the set so far; return the motors it drives."""
    motors = _DRIVES[motor]
    if before:  # the first instruction of a set always has its place
        if motor == "A":
            raise ProtocolError(
                "motor A means every motor, so it must be the only instruction in its set",
                column,
            )
        if before[0].motor is ALL_MOTORS:
            raise ProtocolError(
                "motor A already gives every motor an instruction in this set", column
            )
        if motors[0] in seen:
            raise ProtocolError(f"motor {motor} already has an instruction in this set", column)
    seen.update(motors)
    return motors


def _value_too_large(value_text: str, column: int) -> ProtocolError:
    return ProtocolError(
        f"value {_quote(value_text)} is too large: the instruction would last more than "
        "2^63-1 ns (about 292 years)",
        column,
    )


# -- the prefix and the fields' own form --------------------------------------


def _read_prefix(line: str, bang: int) -> tuple[Action, WaitMode, int]:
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


def _split_fields(line: str, pos: int, end: int) -> list[tuple[str, int]]:
    """The comma-separated fields of ``line[pos:end]``, each with its column."""
    fields = []
    column = pos + 1
    for text in line[pos:end].split(","):
        fields.append((text, column))
        column += len(text) + 1
    return fields


def _field_count_error(fields: list[tuple[str, int]], end: int) -> ProtocolError:
    """The error of an instruction whose fields are each right, but not five."""
    if len(fields) < 5:
        return ProtocolError(
            f"an instruction has 5 fields (motor,rotation,unit,value,period), got {len(fields)}",
            end + 1,
        )
    return ProtocolError(
        "unexpected ',': an instruction has exactly 5 fields (motor,rotation,unit,value,period)",
        fields[5][1] - 1,
    )


def _check_form(name: str, text: str, column: int) -> None:
    """Raise if ``text`` is not a well-formed field ``name`` (a letter or a number)."""
    if name in _LETTERS:
        if text not in _LETTERS[name]:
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


# -- messages -----------------------------------------------------------------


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


# -- for callers that hold no Parser ----------------------------------------

_last = Parser(DEFAULT_ARM)


def parse(line: str, arm: ArmSpec = DEFAULT_ARM) -> Command:
    """``Parser(arm).parse(line)``, with the parser of the arm last asked for kept.

    A caller that parses for several arms in turn, or wants its own cache,
    holds a ``Parser`` of its own.
    """
    global _last  # noqa: PLW0603 - one slot, compared by identity: no hashing of the arm
    parser = _last
    if parser.arm is not arm:
        parser = _last = Parser(arm)
    return parser.parse(line)
