"""Properties of the protocol layer, checked with hypothesis.

- Any text gives a ``Command`` or a ``ProtocolError`` with a sensible column,
  never another exception.
- Every valid command survives ``parse(format_command(c)) == c``, and its line
  is printable ASCII within the line limit.
- The line reader gives the same lines however the same bytes are chunked.
"""

from __future__ import annotations

import itertools
from decimal import Decimal

from hypothesis import given, settings
from hypothesis import strategies as st

from halfstep.errors import ProtocolError
from halfstep.protocol import (
    ALL_MOTORS,
    DEFAULT_ARM,
    MAX_LINE_BYTES,
    Action,
    ChainModifier,
    Command,
    Instruction,
    InstructionSet,
    LineReader,
    Motor,
    MotorSelector,
    Overlong,
    Rotation,
    SpecialAction,
    SpecialKind,
    Unit,
    WaitMode,
    check,
    format_command,
    parse,
)

FAST = settings(max_examples=300, deadline=None)


def parse_outcome(line: str) -> Command | ProtocolError:
    """Parse ``line``; anything but a Command or a ProtocolError fails the test."""
    try:
        return parse(line)
    except ProtocolError as error:
        return error


def assert_well_behaved(line: str) -> None:
    outcome = parse_outcome(line)
    if isinstance(outcome, ProtocolError):
        assert outcome.column is not None
        assert 1 <= outcome.column <= len(line) + 1
        assert str(outcome) == f"column {outcome.column}: {outcome.message}"
        assert "\n" not in str(outcome)  # it must fit on one reply line
    else:
        # What was accepted has a canonical form that means the same.
        assert parse(format_command(outcome)) == outcome


# --- any text ------------------------------------------------------------------


@FAST
@given(st.text())
def test_any_text_is_a_command_or_a_protocol_error(line: str) -> None:
    assert_well_behaved(line)


@FAST
@given(st.binary())
def test_any_bytes_read_as_latin1_are_a_command_or_a_protocol_error(raw: bytes) -> None:
    assert_well_behaved(raw.decode("latin-1"))


GRAMMAR_CHARS = "0123456789.,|!LRNIHDSUCAMWAT+-e_x \r\t\x00\x7f\xff"


@FAST
@given(st.text(alphabet=GRAMMAR_CHARS, max_size=40))
def test_text_from_the_grammar_alphabet_is_well_behaved(line: str) -> None:
    assert_well_behaved(line)


# --- valid commands ------------------------------------------------------------

# Bounded so that no instruction is too large to represent (section 2):
# at most 10^7 half-steps (10^8 for degrees) or seconds, periods up to 10001.
values = st.builds(
    lambda digits, exponent: Decimal(digits).scaleb(exponent),
    st.integers(0, 10**5),
    st.integers(-12, 2),
)
zeros = st.builds(lambda exponent: Decimal(0).scaleb(exponent), st.integers(-6, 3))
periods = st.builds(
    lambda digits, exponent: 1 + Decimal(digits).scaleb(exponent),
    st.integers(0, 10**4),
    st.integers(-6, 0),
)


def has_degrees(selector: MotorSelector) -> bool:
    motors = (selector,) if isinstance(selector, Motor) else tuple(Motor)
    return all(DEFAULT_ARM[m].has_degrees for m in motors)


@st.composite
def instructions(draw: st.DrawFn, selector: MotorSelector) -> Instruction:
    rotation = draw(st.sampled_from(Rotation))
    if rotation is Rotation.INITIAL:
        unit = Unit.UNLIMITED
    else:
        units = [u for u in Unit if u is not Unit.DEGREES or has_degrees(selector)]
        unit = draw(st.sampled_from(units))
    value = draw(zeros if unit is Unit.UNLIMITED else values)
    return Instruction(selector, rotation, unit, value, draw(periods))


@st.composite
def instruction_sets(draw: st.DrawFn) -> InstructionSet:
    if draw(st.booleans()):
        return InstructionSet((draw(instructions(ALL_MOTORS)),))
    motors = draw(st.lists(st.sampled_from(Motor), min_size=1, max_size=6, unique=True))
    return InstructionSet(tuple(draw(instructions(m)) for m in motors))


chain_modifiers = st.builds(
    ChainModifier, st.sampled_from(Action), st.sampled_from(WaitMode), instruction_sets()
)
commands: st.SearchStrategy[Command] = st.one_of(
    st.sampled_from(SpecialKind).map(SpecialAction), chain_modifiers
)


def is_printable_ascii(line: str) -> bool:
    return all(0x21 <= ord(char) <= 0x7E for char in line)


@FAST
@given(commands)
def test_format_then_parse_gives_the_command_back(command: Command) -> None:
    line = format_command(command)
    assert is_printable_ascii(line)
    assert len(line.encode("ascii")) <= MAX_LINE_BYTES
    assert parse(line) == command
    assert check(command) == command
    assert format_command(parse(line)) == line  # canonical: formatting is stable


@FAST
@given(commands, st.data())
def test_a_mutated_command_is_well_behaved(command: Command, data: st.DataObject) -> None:
    line = format_command(command)
    position = data.draw(st.integers(0, len(line)))
    char = data.draw(st.sampled_from(GRAMMAR_CHARS))
    edit = data.draw(st.sampled_from(["insert", "replace", "delete"]))
    if edit == "insert":
        line = line[:position] + char + line[position:]
    elif edit == "replace":
        line = line[:position] + char + line[position + 1 :]
    else:
        line = line[:position] + line[position + 1 :]
    assert_well_behaved(line)


def test_formatted_lines_spell_out_prefix_and_plain_decimals() -> None:
    command = ChainModifier(
        Action.CANCEL,
        WaitMode.WAIT,
        InstructionSet(
            (
                Instruction(
                    Motor.BASE, Rotation.LEFT, Unit.HALF_STEPS, Decimal("5E+3"), Decimal(1)
                ),
                Instruction(
                    Motor.PLIER, Rotation.RIGHT, Unit.SECONDS, Decimal("1E-7"), Decimal("2.50")
                ),
            )
        ),
    )
    assert format_command(command) == "C!W!0,L,H,5000,1|5,R,S,0.0000001,2.50"
    assert format_command(parse("0,L,H,5.,1")) == "C!W!0,L,H,5,1"
    assert format_command(parse("0,L,H,.25,1")) == "C!W!0,L,H,0.25,1"
    assert format_command(SpecialAction(SpecialKind.REINIT)) == "R!!"


def test_negative_zero_is_formatted_as_zero() -> None:
    # Decimal(0) * -1 is Decimal('-0'): a valid zero that code may well build.
    command = ChainModifier(
        Action.APPEND,
        WaitMode.DEFAULT,
        InstructionSet(
            (Instruction(ALL_MOTORS, Rotation.STOP, Unit.UNLIMITED, Decimal("-0.0"), Decimal(1)),)
        ),
    )
    assert format_command(command) == "A!D!A,N,U,0.0,1"
    assert check(command) == command


# --- the line reader, whatever the chunking -------------------------------------

PIECES = [b"a", b"bc", b"\r", b"\n", b"\r\n", b"\n\n", b"I!!", b"\x00", b"\xff"]


def reference_lines(data: bytes, limit: int) -> tuple[list[bytes | Overlong], int]:
    """Section 1 read literally: the lines of ``data`` and the bytes left buffered."""
    *complete, tail = data.split(b"\n")
    out: list[bytes | Overlong] = []
    for raw in complete:
        line = raw[:-1] if raw.endswith(b"\r") else raw
        if len(line) > limit:
            out.append(Overlong(limit))
        elif line:
            out.append(line)
    if len(tail) > limit + 1:  # too long whatever comes next: reported at once
        out.append(Overlong(limit))
        return out, 0
    return out, len(tail)


@FAST
@given(
    st.lists(st.sampled_from(PIECES), max_size=60).map(b"".join),
    st.lists(st.integers(0, 400), max_size=20),
    st.sampled_from([1, 2, 3, 5, 8, MAX_LINE_BYTES]),
)
def test_line_reader_ignores_chunking(data: bytes, cuts: list[int], limit: int) -> None:
    bounds = sorted({0, len(data), *(c for c in cuts if c <= len(data))})
    reader = LineReader(max_line_bytes=limit)
    out: list[bytes | Overlong] = []
    for start, end in itertools.pairwise(bounds):
        out += reader.feed(data[start:end])
        assert reader.buffered <= limit + 1
    expected, left = reference_lines(data, limit)
    assert out == expected
    assert reader.buffered == left

    whole = LineReader(max_line_bytes=limit)
    assert whole.feed(data) == expected
    bytewise = LineReader(max_line_bytes=limit)
    assert [line for i in range(len(data)) for line in bytewise.feed(data[i : i + 1])] == expected
