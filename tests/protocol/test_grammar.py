"""The grammar of docs/protocol.md sections 1-2, pinned rule by rule.

Every rejected line is checked for its exact column and its exact message, so
a frontend author can rely on both.
"""

from __future__ import annotations

import time
from decimal import Decimal
from fractions import Fraction

import pytest

from halfstep.errors import ProtocolError
from halfstep.protocol import (
    ALL_MOTORS,
    DEFAULT_ARM,
    MAX_LINE_BYTES,
    OVERLONG_MESSAGE,
    Action,
    ArmSpec,
    ChainModifier,
    Command,
    Instruction,
    InstructionSet,
    Motor,
    MotorSpec,
    Rotation,
    SpecialAction,
    SpecialKind,
    Unit,
    WaitMode,
    parse,
)


def ins(motor: str, rotation: str, unit: str, value: str, period: str) -> Instruction:
    """An instruction from its wire letters, for compact tables."""
    selector = ALL_MOTORS if motor == "A" else Motor(int(motor))
    return Instruction(selector, Rotation(rotation), Unit(unit), Decimal(value), Decimal(period))


def chain(action: str, wait: str, *instructions: Instruction) -> ChainModifier:
    return ChainModifier(Action(action), WaitMode(wait), InstructionSet(instructions))


def rejected(line: str, arm: ArmSpec = DEFAULT_ARM) -> ProtocolError:
    with pytest.raises(ProtocolError) as info:
        parse(line, arm)
    return info.value


# --- the six examples of command-protocol.txt -------------------------------

EXAMPLES: list[tuple[str, Command]] = [
    (
        "C!W!0,L,D,40,1",
        ChainModifier(
            Action.CANCEL,
            WaitMode.WAIT,
            InstructionSet(
                (Instruction(Motor.BASE, Rotation.LEFT, Unit.DEGREES, Decimal(40), Decimal(1)),)
            ),
        ),
    ),
    (
        "A!W!1,R,S,5.2,3",
        ChainModifier(
            Action.APPEND,
            WaitMode.WAIT,
            InstructionSet(
                (
                    Instruction(
                        Motor.SHOULDER, Rotation.RIGHT, Unit.SECONDS, Decimal("5.2"), Decimal(3)
                    ),
                )
            ),
        ),
    ),
    (
        "C!W!A,N,U,0,1",
        ChainModifier(
            Action.CANCEL,
            WaitMode.WAIT,
            InstructionSet(
                (Instruction(ALL_MOTORS, Rotation.STOP, Unit.UNLIMITED, Decimal(0), Decimal(1)),)
            ),
        ),
    ),
    (
        "C!W!2,R,H,150,1|3,L,H,150,1",
        ChainModifier(
            Action.CANCEL,
            WaitMode.WAIT,
            InstructionSet(
                (
                    Instruction(
                        Motor.ELBOW, Rotation.RIGHT, Unit.HALF_STEPS, Decimal(150), Decimal(1)
                    ),
                    Instruction(
                        Motor.WRIST, Rotation.LEFT, Unit.HALF_STEPS, Decimal(150), Decimal(1)
                    ),
                )
            ),
        ),
    ),
    (
        "M!D!0,L,H,600,2",
        ChainModifier(
            Action.MERGE,
            WaitMode.DEFAULT,
            InstructionSet(
                (Instruction(Motor.BASE, Rotation.LEFT, Unit.HALF_STEPS, Decimal(600), Decimal(2)),)
            ),
        ),
    ),
    (
        "C!W!0,I,U,0,4",
        ChainModifier(
            Action.CANCEL,
            WaitMode.WAIT,
            InstructionSet(
                (Instruction(Motor.BASE, Rotation.INITIAL, Unit.UNLIMITED, Decimal(0), Decimal(4)),)
            ),
        ),
    ),
]


@pytest.mark.parametrize(("line", "expected"), EXAMPLES, ids=[line for line, _ in EXAMPLES])
def test_examples_of_the_original_text(line: str, expected: Command) -> None:
    assert parse(line) == expected


def test_example_value_is_an_exact_decimal() -> None:
    command = parse("A!W!1,R,S,5.2,3")
    assert isinstance(command, ChainModifier)
    value = command.instruction_set.instructions[0].value
    assert isinstance(value, Decimal)
    assert value == Decimal("5.2")
    assert value != Decimal(float(value))  # exact, not the nearest float


# --- accepted lines ----------------------------------------------------------

ACCEPTED: list[tuple[str, str, Command]] = [
    # A bare instruction set means C!W!.
    ("bare-set", "0,L,H,1,1", chain("C", "W", ins("0", "L", "H", "1", "1"))),
    (
        "bare-set-two",
        "4,R,S,2,1|1,N,U,0,1",
        chain("C", "W", ins("4", "R", "S", "2", "1"), ins("1", "N", "U", "0", "1")),
    ),
    ("bare-set-all", "A,N,U,0,1", chain("C", "W", ins("A", "N", "U", "0", "1"))),
    # Every action and wait mode.
    ("C-W", "C!W!0,L,H,1,1", chain("C", "W", ins("0", "L", "H", "1", "1"))),
    ("C-N", "C!N!0,L,H,1,1", chain("C", "N", ins("0", "L", "H", "1", "1"))),
    ("C-D", "C!D!0,L,H,1,1", chain("C", "D", ins("0", "L", "H", "1", "1"))),
    ("A-N", "A!N!0,L,H,1,1", chain("A", "N", ins("0", "L", "H", "1", "1"))),
    ("M-W", "M!W!0,L,H,1,1", chain("M", "W", ins("0", "L", "H", "1", "1"))),
    ("M-N", "M!N!0,L,H,1,1", chain("M", "N", ins("0", "L", "H", "1", "1"))),
    # Every motor, every rotation, every unit.
    (
        "six-motors",
        "0,L,H,1,1|1,R,D,2,1|2,N,S,3,1|3,I,U,0,1|4,L,U,0,1|5,R,H,6,1",
        chain(
            "C",
            "W",
            ins("0", "L", "H", "1", "1"),
            ins("1", "R", "D", "2", "1"),
            ins("2", "N", "S", "3", "1"),
            ins("3", "I", "U", "0", "1"),
            ins("4", "L", "U", "0", "1"),
            ins("5", "R", "H", "6", "1"),
        ),
    ),
    ("D-motors-0-4", "4,L,D,90,1", chain("C", "W", ins("4", "L", "D", "90", "1"))),
    ("N-with-D", "0,N,D,10,1", chain("C", "W", ins("0", "N", "D", "10", "1"))),
    ("plier-H", "5,L,H,3,1", chain("C", "W", ins("5", "L", "H", "3", "1"))),
    # Plain decimals.
    ("value-int", "0,L,H,5,1", chain("C", "W", ins("0", "L", "H", "5", "1"))),
    ("value-trailing-dot", "0,L,H,5.,1", chain("C", "W", ins("0", "L", "H", "5", "1"))),
    ("value-fraction", "0,L,H,5.25,1", chain("C", "W", ins("0", "L", "H", "5.25", "1"))),
    ("value-leading-dot", "0,L,H,.25,1", chain("C", "W", ins("0", "L", "H", "0.25", "1"))),
    ("value-zero", "0,L,H,0,1", chain("C", "W", ins("0", "L", "H", "0", "1"))),
    ("value-leading-zeros", "0,L,H,007.50,1", chain("C", "W", ins("0", "L", "H", "7.5", "1"))),
    ("period-trailing-dot", "0,L,H,1,2.", chain("C", "W", ins("0", "L", "H", "1", "2"))),
    ("period-fraction", "0,L,H,1,2.5", chain("C", "W", ins("0", "L", "H", "1", "2.5"))),
    # period >= 1, read exactly.
    ("period-1", "0,L,H,1,1", chain("C", "W", ins("0", "L", "H", "1", "1"))),
    ("period-1.0", "0,L,H,1,1.0", chain("C", "W", ins("0", "L", "H", "1", "1"))),
    (
        "period-just-above-1",
        "0,L,H,1,1.0000000000000000000000001",
        chain("C", "W", ins("0", "L", "H", "1", "1.0000000000000000000000001")),
    ),
    # Unit U needs value 0, in any spelling.
    ("U-0", "0,L,U,0,1", chain("C", "W", ins("0", "L", "U", "0", "1"))),
    ("U-0.0", "0,L,U,0.0,1", chain("C", "W", ins("0", "L", "U", "0", "1"))),
    ("U-.0", "0,L,U,.0,1", chain("C", "W", ins("0", "L", "U", "0", "1"))),
    ("U-0.", "0,R,U,0.,1", chain("C", "W", ins("0", "R", "U", "0", "1"))),
    ("U-000", "0,R,U,000,1", chain("C", "W", ins("0", "R", "U", "0", "1"))),
    # Rotation I with unit U.
    ("I-U", "2,I,U,0,3", chain("C", "W", ins("2", "I", "U", "0", "3"))),
    ("A-I-U", "A,I,U,0,1", chain("C", "W", ins("A", "I", "U", "0", "1"))),
    # A alone in its set.
    ("A-alone", "M!N!A,L,H,10,2", chain("M", "N", ins("A", "L", "H", "10", "2"))),
]


@pytest.mark.parametrize(
    ("line", "expected"),
    [(line, cmd) for _, line, cmd in ACCEPTED],
    ids=[i for i, _, _ in ACCEPTED],
)
def test_accepted(line: str, expected: Command) -> None:
    assert parse(line) == expected


@pytest.mark.parametrize(
    ("line", "kind"),
    [("I!!", SpecialKind.INFO), ("C!!", SpecialKind.COUNTER_RESET), ("R!!", SpecialKind.REINIT)],
    ids=["info", "counter-reset", "reinit"],
)
def test_special_actions(line: str, kind: SpecialKind) -> None:
    assert parse(line) == SpecialAction(kind)


def test_bare_set_equals_cancel_wait() -> None:
    line = "2,R,H,150,1|3,L,H,150,1"
    assert parse(line) == parse("C!W!" + line)


# --- rejected lines: (id, line, column, message) -----------------------------

UPPER = " (letters are upper case only)"
FIELDS5 = "an instruction has 5 fields (motor,rotation,unit,value,period), got"
EXTRA_COMMA = (
    "unexpected ',': an instruction has exactly 5 fields (motor,rotation,unit,value,period)"
)
NOT_PLAIN = "must be a plain decimal number (digits and at most one '.'), got"
BANG = "unexpected '!': the instruction set has none"
MISSING = "an instruction is missing here: instructions are separated by a single '|'"
NO_WAIT = (
    "expected a wait mode and '!' after the action: "
    "action and wait mode come together or not at all (e.g. 'C!W!')"
)

REJECTED: list[tuple[str, str, int, str]] = [
    # action and waitMode together or not at all
    ("action-without-wait", "C!0,L,H,1,1", 3, NO_WAIT),
    ("action-bang-only", "C!", 3, NO_WAIT),
    ("wait-empty", "C!!0,L,H,1,1", 4, "a special action is exactly 'C!!'; nothing may follow it"),
    ("wait-missing", "A!!0,L,H,1,1", 3, "wait mode is missing; expected one of W, N, D"),
    ("action-missing", "!W!0,L,H,1,1", 1, "action is missing; expected one of C, A, M"),
    ("action-unknown", "X!W!0,L,H,1,1", 1, "action must be one of C, A, M, got 'X'"),
    ("action-two-letters", "CC!W!0,L,H,1,1", 2, "expected '!' after the action 'C', got 'C'"),
    ("wait-unknown", "C!X!0,L,H,1,1", 3, "wait mode must be one of W, N, D, got 'X'"),
    ("wait-two-letters", "C!WW!0,L,H,1,1", 4, "expected '!' after the wait mode 'W', got 'W'"),
    # upper case only
    ("lower-action", "c!W!0,L,H,1,1", 1, "action must be one of C, A, M, got 'c'" + UPPER),
    ("lower-wait", "C!w!0,L,H,1,1", 3, "wait mode must be one of W, N, D, got 'w'" + UPPER),
    ("lower-motor", "a,L,H,1,1", 1, "motor must be one of 0, 1, 2, 3, 4, 5, A, got 'a'" + UPPER),
    ("lower-rotation", "0,l,H,1,1", 3, "rotation must be one of L, R, N, I, got 'l'" + UPPER),
    ("lower-unit", "0,L,h,1,1", 5, "unit must be one of H, D, S, U, got 'h'" + UPPER),
    (
        "lower-special",
        "i!!",
        1,
        "special action must be one of I, C, R, got 'i'" + UPPER,
    ),
    ("lower-all", "c!w!0,l,h,1,1", 1, "action must be one of C, A, M, got 'c'" + UPPER),
    # special actions are exactly I!!, C!!, R!!
    ("I!!x", "I!!x", 4, "a special action is exactly 'I!!'; nothing may follow it"),
    ("C!!!", "C!!!", 4, "a special action is exactly 'C!!'; nothing may follow it"),
    (
        "R!!-set",
        "R!!0,L,H,1,1",
        4,
        "a special action is exactly 'R!!'; nothing may follow it",
    ),
    ("X!!", "X!!", 1, "special action must be one of I, C, R, got 'X'"),
    ("A!!", "A!!", 1, "special action must be one of I, C, R, got 'A'"),
    ("M!!", "M!!", 1, "special action must be one of I, C, R, got 'M'"),
    ("I!", "I!", 1, "action must be one of C, A, M, got 'I' (the special action is written 'I!!')"),
    ("lone-bang", "!", 1, "action is missing; expected one of C, A, M"),
    ("double-bang", "!!", 1, "action is missing; expected one of C, A, M"),
    ("empty-line", "", 1, "empty command"),
    # units
    ("unit-T", "C!W!0,L,T,1,1", 9, "unit must be one of H, D, S, U, got 'T'"),
    ("unit-T-bare", "0,L,T,1,1", 5, "unit must be one of H, D, S, U, got 'T'"),
    ("unit-missing", "0,L,,1,1", 5, "unit is missing; expected one of H, D, S, U"),
    # motors and rotations
    ("motor-6", "6,L,H,1,1", 1, "motor must be one of 0, 1, 2, 3, 4, 5, A, got '6'"),
    ("motor-10", "10,L,H,1,1", 2, "expected ',' after the motor '1', got '0'"),
    ("motor-missing", ",L,H,1,1", 1, "motor is missing; expected one of 0, 1, 2, 3, 4, 5, A"),
    ("rotation-X", "0,X,H,1,1", 3, "rotation must be one of L, R, N, I, got 'X'"),
    ("rotation-missing", "0,,H,1,1", 3, "rotation is missing; expected one of L, R, N, I"),
    # plain decimals: the column is the first offending character
    ("value-plus", "0,L,H,+5,1", 7, "value takes no sign, got '+5'"),
    ("value-minus", "0,L,H,-5,1", 7, "value takes no sign, got '-5'"),
    ("value-minus-zero", "0,L,U,-0,1", 7, "value takes no sign, got '-0'"),
    ("period-plus", "0,L,H,5,+2", 9, "period takes no sign, got '+2'"),
    ("value-exponent", "0,L,H,1e5,1", 8, f"value {NOT_PLAIN} '1e5'"),
    ("value-exponent-upper", "0,L,H,1.5E3,1", 10, f"value {NOT_PLAIN} '1.5E3'"),
    ("period-exponent", "0,L,H,1,2e0", 10, f"period {NOT_PLAIN} '2e0'"),
    ("value-inf", "0,L,H,inf,1", 7, f"value {NOT_PLAIN} 'inf'"),
    ("value-Infinity", "0,L,H,Infinity,1", 7, f"value {NOT_PLAIN} 'Infinity'"),
    ("value-nan", "0,L,H,nan,1", 7, f"value {NOT_PLAIN} 'nan'"),
    ("period-NaN", "0,L,H,1,NaN", 9, f"period {NOT_PLAIN} 'NaN'"),
    ("value-underscore", "0,L,H,1_000,1", 8, f"value {NOT_PLAIN} '1_000'"),
    ("period-underscore", "0,L,H,1,1_0", 10, f"period {NOT_PLAIN} '1_0'"),
    ("value-hex", "0,L,H,0x10,1", 8, f"value {NOT_PLAIN} '0x10'"),
    (
        "value-space",
        "0,L,H,1 0,1",
        8,
        "a space is not allowed: commands are printable ASCII only",
    ),
    ("value-comma", "0,L,H,1,5,1", 10, EXTRA_COMMA),
    ("period-comma", "0,L,H,1,1,5", 10, EXTRA_COMMA),
    ("value-second-dot", "0,L,H,1.2.3,1", 10, f"value {NOT_PLAIN} '1.2.3'"),
    ("value-two-dots", "0,L,H,..5,1", 8, f"value {NOT_PLAIN} '..5'"),
    ("period-second-dot", "0,L,H,1,1..", 11, f"period {NOT_PLAIN} '1..'"),
    ("value-empty", "0,L,H,,1", 7, "value is missing; expected a decimal number"),
    ("period-empty", "0,L,H,1,", 9, "period is missing; expected a decimal number"),
    ("value-lone-dot", "0,L,H,.,1", 7, "value '.' has no digits"),
    ("period-lone-dot", "0,L,H,1,.", 9, "period '.' has no digits"),
    # period >= 1
    ("period-0.999", "0,L,H,1,0.999", 9, "period must be at least 1, got '0.999'"),
    ("period-0", "0,L,H,1,0", 9, "period must be at least 1, got '0'"),
    ("period-.5", "0,L,H,1,.5", 9, "period must be at least 1, got '.5'"),
    (
        # A float would round this to 1.0; the exact decimal is below 1.
        "period-just-below-1",
        "0,L,H,1,0.99999999999999999999",
        9,
        "period must be at least 1, got '0.99999999999999999999'",
    ),
    # unit U needs value 0
    ("U-value-1", "0,L,U,1,1", 7, "value must be 0 when unit is U, got '1'"),
    ("U-value-.5", "0,L,U,.5,1", 7, "value must be 0 when unit is U, got '.5'"),
    (
        "U-value-tiny",
        "0,L,U,0.0000000000000000000000001,1",
        7,
        "value must be 0 when unit is U, got '0.000000000000000000'...",
    ),
    # rotation I needs unit U
    ("I-H", "0,I,H,0,1", 5, "unit must be U when rotation is I, got 'H'"),
    ("I-D", "0,I,D,0,1", 5, "unit must be U when rotation is I, got 'D'"),
    ("I-S", "0,I,S,1,1", 5, "unit must be U when rotation is I, got 'S'"),
    ("I-H-second", "1,L,H,1,1|0,I,H,0,1", 15, "unit must be U when rotation is I, got 'H'"),
    # one instruction per motor; A counts as every motor
    (
        "duplicate-motor",
        "0,L,H,1,1|0,R,H,1,1",
        11,
        "motor 0 already has an instruction in this set",
    ),
    (
        "duplicate-motor-later",
        "C!W!1,L,H,1,1|2,L,H,1,1|1,N,U,0,1",
        25,
        "motor 1 already has an instruction in this set",
    ),
    (
        "A-then-motor",
        "A,L,H,1,1|3,L,H,1,1",
        11,
        "motor A already gives every motor an instruction in this set",
    ),
    (
        "motor-then-A",
        "3,L,H,1,1|A,L,H,1,1",
        11,
        "motor A means every motor, so it must be the only instruction in its set",
    ),
    (
        "A-twice",
        "A,L,H,1,1|A,L,H,1,1",
        11,
        "motor A means every motor, so it must be the only instruction in its set",
    ),
    # unit D needs a degree scale: the plier has none by default
    (
        "D-plier",
        "5,L,D,10,1",
        5,
        "unit D needs a degree scale, and motor 5 (plier) has none: use H, "
        "or set halfsteps_per_degree in the configuration",
    ),
    (
        "D-plier-stop",
        "M!N!5,N,D,10,1",
        9,
        "unit D needs a degree scale, and motor 5 (plier) has none: use H, "
        "or set halfsteps_per_degree in the configuration",
    ),
    (
        "D-all",
        "A,R,D,10,1",
        5,
        "unit D needs a degree scale, and motor 5 (plier) has none: use H, "
        "or set halfsteps_per_degree in the configuration",
    ),
    # empty set, empty instruction, wrong field counts
    ("empty-set", "C!W!", 5, "the instruction set is empty"),
    ("empty-set-A-N", "A!N!", 5, "the instruction set is empty"),
    ("empty-instruction", "0,L,H,1,1||1,L,H,1,1", 11, MISSING),
    ("empty-instruction-first", "|0,L,H,1,1", 1, MISSING),
    ("empty-instruction-last", "C!W!0,L,H,1,1|", 15, MISSING),
    ("only-bar", "C!W!|", 5, MISSING),
    ("one-field", "0", 2, f"{FIELDS5} 1"),
    ("four-fields", "0,L,H,1", 8, f"{FIELDS5} 4"),
    ("four-fields-second", "0,L,H,1,1|1,L,H,1", 18, f"{FIELDS5} 4"),
    ("six-fields", "0,L,H,1,1,1", 10, EXTRA_COMMA),
    ("trailing-comma", "0,L,H,1,1,", 10, EXTRA_COMMA),
    # a stray '!' is reported where it is, not as a bad prefix
    ("bang-in-set", "C!W!0,L,H,1,1!", 14, BANG),
    (
        "bang-after-prefix",
        "C!W!!0,L,H,1,1",
        5,
        "motor must be one of 0, 1, 2, 3, 4, 5, A, got '!0'",
    ),
    ("bang-in-bare-set", "0,L,H,1,1!", 10, BANG),
    ("bang-in-bare-value", "0,L,H,1!,1", 8, BANG),
    (
        "bang-as-instruction",
        "C!W!0,L,H,1,1|!",
        15,
        "motor must be one of 0, 1, 2, 3, 4, 5, A, got '!'",
    ),
    ("bang-after-bad-field", "C!W!0,X,H,1,1!", 7, "rotation must be one of L, R, N, I, got 'X'"),
]


@pytest.mark.parametrize(
    ("line", "column", "message"),
    [(line, column, message) for _, line, column, message in REJECTED],
    ids=[i for i, _, _, _ in REJECTED],
)
def test_rejected(line: str, column: int, message: str) -> None:
    error = rejected(line)
    assert error.column == column
    assert error.message == message
    assert str(error) == f"column {column}: {message}"


def test_rejected_table_ids_are_unique() -> None:
    ids = [i for i, _, _, _ in REJECTED] + [i for i, _, _ in ACCEPTED]
    assert len(ids) == len(set(ids))


def test_the_documented_example_message() -> None:
    assert str(rejected("C!W!0,L,T,1,1")) == "column 9: unit must be one of H, D, S, U, got 'T'"


def test_action_and_wait_mode_come_together() -> None:
    assert str(rejected("C!0,L,H,1,1")) == f"column 3: {NO_WAIT}"


def test_long_text_is_cut_short_in_messages() -> None:
    error = rejected("0,L,H,1,1|1,L,H,1,abcdefghijklmnopqrstuvwxyz")
    assert str(error) == f"column 19: period {NOT_PLAIN} 'abcdefghijklmnopqrst'..."


# --- unit D and the configured arm ------------------------------------------


def arm_with(plier_scale: Fraction, elbow_scale: Fraction | None = None) -> ArmSpec:
    motors = list(DEFAULT_ARM.motors)
    motors[Motor.PLIER] = MotorSpec("gripper", Fraction(1, 1000), plier_scale)
    if elbow_scale is not None:
        motors[Motor.ELBOW] = MotorSpec("elbow", Fraction(1, 1000), elbow_scale)
    return ArmSpec(tuple(motors))


def test_default_arm_has_no_degree_scale_for_the_plier() -> None:
    assert [DEFAULT_ARM[m].has_degrees for m in Motor] == [True] * 5 + [False]


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        ("5,L,D,10,1", chain("C", "W", ins("5", "L", "D", "10", "1"))),
        ("A,R,D,10,2", chain("C", "W", ins("A", "R", "D", "10", "2"))),
        ("M!N!5,N,D,1.5,1", chain("M", "N", ins("5", "N", "D", "1.5", "1"))),
    ],
    ids=["plier", "all", "plier-stop"],
)
def test_unit_D_with_a_plier_scale(line: str, expected: Command) -> None:
    arm = arm_with(Fraction(2))
    assert parse(line, arm) == expected
    with pytest.raises(ProtocolError):
        parse(line)  # the same line with the default arm


def test_unit_D_names_the_motor_without_a_scale() -> None:
    arm = arm_with(Fraction(2), elbow_scale=Fraction(0))
    assert str(rejected("A,R,D,10,1", arm)) == (
        "column 5: unit D needs a degree scale, and motor 2 (elbow) has none: use H, "
        "or set halfsteps_per_degree in the configuration"
    )
    assert str(rejected("0,L,H,1,1|2,L,D,1,1", arm)) == (
        "column 15: unit D needs a degree scale, and motor 2 (elbow) has none: use H, "
        "or set halfsteps_per_degree in the configuration"
    )
    assert parse("5,L,D,1,1", arm) == chain("C", "W", ins("5", "L", "D", "1", "1"))


# --- too-large values and periods: ERR, never a crash or a hang --------------

TOO_LARGE_VALUE = "is too large: the instruction would last more than 2^63-1 ns (about 292 years)"
TOO_LARGE_PERIOD = "is too large: one half-step of motor 0 would take more than 2^63-1 ns"
HUGE = "9" * 4000  # thousands of digits, still within one 4096-byte line
HUGE_QUOTED = "'" + "9" * 20 + "'..."

TOO_LARGE: list[tuple[str, str, int, str]] = [
    (
        "S-just-over",
        "0,L,S,9223372036.854775808,1",
        7,
        f"value '9223372036.854775808' {TOO_LARGE_VALUE}",
    ),
    (
        "S-stop",
        "0,N,S,9223372036.854775808,1",
        7,
        f"value '9223372036.854775808' {TOO_LARGE_VALUE}",
    ),
    ("H-over", "0,L,H,9223372036855,1", 7, f"value '9223372036855' {TOO_LARGE_VALUE}"),
    ("H-slow", "0,L,H,10000000000,1000", 7, f"value '10000000000' {TOO_LARGE_VALUE}"),
    ("D-over", "0,L,D,1000000000000,1", 7, f"value '1000000000000' {TOO_LARGE_VALUE}"),
    ("S-huge", f"0,L,S,{HUGE},1", 7, f"value {HUGE_QUOTED} {TOO_LARGE_VALUE}"),
    ("H-huge", f"0,R,H,{HUGE},1", 7, f"value {HUGE_QUOTED} {TOO_LARGE_VALUE}"),
    ("D-huge", f"1,L,D,{HUGE},1", 7, f"value {HUGE_QUOTED} {TOO_LARGE_VALUE}"),
    ("N-H-huge", f"0,N,H,{HUGE},1", 7, f"value {HUGE_QUOTED} {TOO_LARGE_VALUE}"),
    ("A-H-huge", f"A,L,H,{HUGE}.5,1", 7, f"value {HUGE_QUOTED} {TOO_LARGE_VALUE}"),
    ("prefixed-huge", f"M!N!0,L,H,{HUGE},1", 11, f"value {HUGE_QUOTED} {TOO_LARGE_VALUE}"),
    # Too large at any period comes before a period below 1, on either path.
    ("H-over-period-0", "0,L,H,9223372036855,0", 7, f"value '9223372036855' {TOO_LARGE_VALUE}"),
    ("D-over-period-half", "0,L,D,1000000000000,.5", 7, f"value '1000000000000' {TOO_LARGE_VALUE}"),
    ("H-over-period-0x", "0,L,H,9223372036855,0x", 7, f"value '9223372036855' {TOO_LARGE_VALUE}"),
    (
        "period-just-over",
        "0,L,U,0,9223372036854.775808",
        9,
        f"period '9223372036854.775808' {TOO_LARGE_PERIOD}",
    ),
    ("period-huge-U", f"0,L,U,0,{HUGE}", 9, f"period {HUGE_QUOTED} {TOO_LARGE_PERIOD}"),
    ("period-huge-H", f"0,L,H,1,{HUGE}", 9, f"period {HUGE_QUOTED} {TOO_LARGE_PERIOD}"),
    ("period-huge-S", f"0,L,S,1,{HUGE}", 9, f"period {HUGE_QUOTED} {TOO_LARGE_PERIOD}"),
]


@pytest.mark.parametrize(
    ("line", "column", "message"),
    [(line, column, message) for _, line, column, message in TOO_LARGE],
    ids=[i for i, _, _, _ in TOO_LARGE],
)
def test_too_large_is_an_error_and_quick(line: str, column: int, message: str) -> None:
    assert len(line) <= MAX_LINE_BYTES
    started = time.perf_counter()
    error = rejected(line)
    elapsed = time.perf_counter() - started
    assert str(error) == f"column {column}: {message}"
    assert elapsed < 2.0  # loose: a hang would take far longer


LARGE_BUT_FINE: list[tuple[str, str, Command]] = [
    (
        # exactly 2^63-1 ns
        "S-max",
        "0,L,S,9223372036.854775807,1",
        chain("C", "W", ins("0", "L", "S", "9223372036.854775807", "1")),
    ),
    (
        "H-large",
        "0,L,H,9223372036853,1",
        chain("C", "W", ins("0", "L", "H", "9223372036853", "1")),
    ),
    (
        # one half-step of exactly 2^63-1 ns, for ever
        "period-max-U",
        "0,L,U,0,9223372036854.775807",
        chain("C", "W", ins("0", "L", "U", "0", "9223372036854.775807")),
    ),
    (
        "U-huge-zero",
        f"0,L,U,{'0' * 4000},1",
        chain("C", "W", ins("0", "L", "U", "0", "1")),
    ),
    (
        "tiny-value",
        f"0,L,H,.{'0' * 3999}1,1",
        chain("C", "W", ins("0", "L", "H", f".{'0' * 3999}1", "1")),
    ),
    (
        "period-long-one",
        f"0,L,H,1,1.{'0' * 4000}",
        chain("C", "W", ins("0", "L", "H", "1", "1")),
    ),
]


@pytest.mark.parametrize(
    ("line", "expected"),
    [(line, cmd) for _, line, cmd in LARGE_BUT_FINE],
    ids=[i for i, _, _ in LARGE_BUT_FINE],
)
def test_large_but_representable(line: str, expected: Command) -> None:
    started = time.perf_counter()
    assert parse(line) == expected
    assert time.perf_counter() - started < 2.0


# --- bytes outside printable ASCII -------------------------------------------

NOT_ASCII = "is not allowed: commands are printable ASCII only"

UNPRINTABLE: list[tuple[str, bytes, int, str]] = [
    ("space", b"C!W!0,L,H,1,1 ", 14, f"a space {NOT_ASCII}"),
    ("leading-space", b" I!!", 1, f"a space {NOT_ASCII}"),
    ("space-in-prefix", b"C! W!0,L,H,1,1", 3, f"a space {NOT_ASCII}"),
    ("tab", b"0,L,H,1,\t1", 9, f"a tab {NOT_ASCII}"),
    ("DEL", b"\x7fI!!", 1, f"byte 0x7F {NOT_ASCII}"),
    ("0x80", b"0,L,H,1\x80,1", 8, f"byte 0x80 {NOT_ASCII}"),
    ("0xFF", b"0,L,H,\xff1,1", 7, f"byte 0xFF {NOT_ASCII}"),
    ("NUL", b"I!!\x00", 4, f"byte 0x00 {NOT_ASCII}"),
    ("NUL-alone", b"\x00", 1, f"byte 0x00 {NOT_ASCII}"),
    ("CR-inside", b"0,L,H,1\r,1", 8, f"byte 0x0D {NOT_ASCII}"),
    ("CR-after-special", b"C!!\r", 4, f"byte 0x0D {NOT_ASCII}"),
    ("ESC", b"0,L,H,1,1\x1b", 10, f"byte 0x1B {NOT_ASCII}"),
    ("invalid-utf8", b"0,L,H,1,\xc3\x28", 9, f"byte 0xC3 {NOT_ASCII}"),
    ("valid-utf8-too", b"0,L,H,\xc3\xa9,1", 7, f"byte 0xC3 {NOT_ASCII}"),
]


@pytest.mark.parametrize(
    ("raw", "column", "message"),
    [(raw, column, message) for _, raw, column, message in UNPRINTABLE],
    ids=[i for i, _, _, _ in UNPRINTABLE],
)
def test_bytes_outside_printable_ascii(raw: bytes, column: int, message: str) -> None:
    # One character per byte, as the session reads lines.
    assert str(rejected(raw.decode("latin-1"))) == f"column {column}: {message}"


def test_character_beyond_latin1_is_named_by_code_point() -> None:
    assert str(rejected("0,L,H,1,1\u20ac")) == f"column 10: character U+20AC {NOT_ASCII}"


@pytest.mark.parametrize("code", [*range(0x21), *range(0x7F, 0x100)], ids=lambda c: f"0x{c:02X}")
def test_every_byte_outside_0x21_0x7e_is_rejected(code: int) -> None:
    error = rejected("0,L,H,1" + chr(code) + ",1")
    assert error.column == 8
    assert error.message.endswith(NOT_ASCII)


def test_printable_ascii_edges_are_not_rejected_as_unprintable() -> None:
    # 0x21 '!' and 0x7E '~' are printable: the error is about the field, not the byte.
    assert str(rejected("0,L,H,1,~")) == f"column 9: period {NOT_PLAIN} '~'"
    assert str(rejected("0,L,H,1,1|~")) == (
        "column 11: motor must be one of 0, 1, 2, 3, 4, 5, A, got '~'"
    )


# --- line length ---------------------------------------------------------------


def padded(length: int) -> str:
    """A valid-looking command of exactly ``length`` characters."""
    head, tail = "C!W!0,L,H,0.", ",1"
    return head + "0" * (length - len(head) - len(tail)) + tail


def test_line_of_4096_bytes_is_accepted() -> None:
    line = padded(MAX_LINE_BYTES)
    assert len(line) == 4096
    assert parse(line) == chain("C", "W", ins("0", "L", "H", "0", "1"))


@pytest.mark.parametrize("length", [4097, 4098, 10_000], ids=["4097", "4098", "10000"])
def test_longer_line_is_rejected(length: int) -> None:
    assert str(rejected(padded(length))) == OVERLONG_MESSAGE


def test_longer_line_with_unprintable_byte_is_rejected() -> None:
    line = padded(5000)[:-1] + "\x00"
    assert str(rejected(line)) == OVERLONG_MESSAGE


# --- errors are ProtocolError with a column -----------------------------------


def test_protocol_error_shape() -> None:
    error = rejected("C!W!0,L,T,1,1")
    assert isinstance(error, ProtocolError)
    assert error.column == 9
    assert error.message == "unit must be one of H, D, S, U, got 'T'"
    assert error.args == ("column 9: unit must be one of H, D, S, U, got 'T'",)


# --- a line means the same whatever came before -----------------------------


def test_result_does_not_depend_on_earlier_lines_or_arms() -> None:
    plier_arm = arm_with(Fraction(2))
    expected = chain("C", "W", ins("5", "L", "D", "1", "1"))
    for _ in range(2):
        assert parse("5,L,D,1,1", plier_arm) == expected
        assert rejected("5,L,D,1,1").column == 5
        assert rejected("5,L,D,1,1", ArmSpec()).column == 5  # equal to the default, not it
    # An instruction seen alone before must still be checked for its place in a set.
    assert parse("0,L,H,1,1") == chain("C", "W", ins("0", "L", "H", "1", "1"))
    assert parse("A,L,H,1,1") == chain("C", "W", ins("A", "L", "H", "1", "1"))
    assert str(rejected("1,L,H,1,1|0,L,H,1,1|0,L,H,1,1")) == (
        "column 21: motor 0 already has an instruction in this set"
    )
    assert str(rejected("0,L,H,1,1|A,L,H,1,1")) == (
        "column 11: motor A means every motor, so it must be the only instruction in its set"
    )
    assert str(rejected("A,L,H,1,1|0,L,H,1,1")) == (
        "column 11: motor A already gives every motor an instruction in this set"
    )
    # The same error twice is the same error.
    assert str(rejected("C!W!0,L,T,1,1")) == str(rejected("C!W!0,L,T,1,1"))
