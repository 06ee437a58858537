"""The ``Parser`` object: one arm, one cache of the lines it has read."""

from __future__ import annotations

from fractions import Fraction

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from halfstep.protocol import (
    DEFAULT_ARM,
    ArmSpec,
    MotorSpec,
    Parser,
    ProtocolError,
    parse,
)

LINES = ["C!W!0,L,D,40,1", "A!W!2,R,H,150,1|3,L,H,150,1", "M!D!0,R,U,0,2", "I!!", "5,R,S,1.5,3"]
BAD = ["C!W!0,L,T,1,1", "C!W!5,L,D,1,1", "0,R,H,1,0", "C!W!0,L,H,1,1|0,R,H,1,1"]


def outcome(parser: Parser, line: str) -> object:
    try:
        return parser.parse(line)
    except ProtocolError as error:
        return (str(error), error.column)


def no_degrees_on_motor_0() -> ArmSpec:
    motors = list(DEFAULT_ARM.motors)
    motors[0] = MotorSpec("base", motors[0].interval, Fraction(0))
    return ArmSpec(tuple(motors))


def test_a_line_read_again_is_the_same_command() -> None:
    parser = Parser()
    first = [parser.parse(line) for line in LINES]
    again = [parser.parse(line) for line in LINES]
    third = [parser.parse(line) for line in LINES]
    assert again == first
    assert all(a is b for a, b in zip(again, third, strict=True))  # kept from the second time


def test_a_line_in_error_is_reported_the_same_every_time() -> None:
    parser = Parser()
    first = [outcome(parser, line) for line in BAD]
    assert all(isinstance(result, tuple) for result in first)
    for _ in range(3):
        assert [outcome(parser, line) for line in BAD] == first


@pytest.mark.parametrize("cache_size", [0, 1, 2, 1024])
def test_the_cache_never_changes_a_result(cache_size: int) -> None:
    reference = Parser(cache_size=0)
    parser = Parser(cache_size=cache_size)
    mixed = (LINES + BAD) * 4
    assert [outcome(parser, line) for line in mixed] == [outcome(reference, line) for line in mixed]


def test_each_parser_judges_by_its_own_arm() -> None:
    other = no_degrees_on_motor_0()
    default, strict = Parser(), Parser(other)
    for _ in range(3):  # and whatever either has cached
        assert default.parse("C!W!0,L,D,40,1") == parse("C!W!0,L,D,40,1")
        assert outcome(strict, "C!W!0,L,D,40,1") == (
            "column 9: unit D needs a degree scale, and motor 0 (base) has none: "
            "use H, or set halfsteps_per_degree in the configuration",
            9,
        )


def test_parse_follows_the_arm_it_is_given_call_by_call() -> None:
    other = no_degrees_on_motor_0()
    for _ in range(3):
        assert parse("C!W!0,L,D,40,1") == parse("C!W!0,L,D,40,1", DEFAULT_ARM)
        with pytest.raises(ProtocolError) as raised:
            parse("C!W!0,L,D,40,1", other)
        assert raised.value.column == 9
        # An arm equal to the default, but another object, judges the same.
        assert parse("C!W!0,L,D,40,1", ArmSpec()) == parse("C!W!0,L,D,40,1")


# Values and periods from tiny to far past the limit (2^63-1 ns: at the default
# 1 ms a half-step, about 9.2e12 half-steps at period 1, or 9.2e9 s).
_DIGITS = st.one_of(
    st.integers(0, 10**17).map(str),
    st.decimals(0, 10**7, places=4, allow_nan=False, allow_infinity=False).map(
        lambda d: format(d, "f")
    ),
    st.sampled_from(["0", "0.000", ".5", "9223372036", "9223372036854", "9223372036854775807"]),
)
_PERIODS = st.one_of(
    st.integers(1, 10**16).map(str),
    st.decimals(1, 10**9, places=4, allow_nan=False, allow_infinity=False).map(
        lambda d: format(d, "f")
    ),
)


@settings(max_examples=2000, deadline=None)
@given(
    st.sampled_from("012345A"),
    st.sampled_from("LRNI"),
    st.sampled_from("HSUD"),
    _DIGITS,
    _PERIODS,
)
def test_a_period_spelt_with_a_leading_zero_reads_the_same(
    motor: str, rotation: str, unit: str, value: str, period: str
) -> None:
    """The same instruction, whether or not the quick acceptance of a move far
    from the limit reads it (it does not read a period spelt ``0...``): the
    same command, or an error both ways, near the limit too."""
    line = f"C!W!{motor},{rotation},{unit},{value},{period}"
    spelt = f"C!W!{motor},{rotation},{unit},{value},0{period}"
    one, other = outcome(Parser(), line), outcome(Parser(), spelt)
    assert isinstance(one, tuple) == isinstance(other, tuple), (line, one, other)
    if not isinstance(one, tuple):
        assert one == other
