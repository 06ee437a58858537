"""The configuration file (decisions.md, section 6): TOML, exact numbers, clear errors."""

from __future__ import annotations

from decimal import Decimal
from fractions import Fraction
from pathlib import Path
from typing import Any

import pytest

from halfstep.cli.main import build_parser
from halfstep.config import DEFAULT_CONFIG, RealtimeMode, load_config, parse_config
from halfstep.config.table import values
from halfstep.errors import ConfigError
from halfstep.protocol import parse
from halfstep.protocol.arm import DEFAULT_ARM
from halfstep.protocol.model import Motor
from halfstep.robots.registry import ROBOT_NAMES

from .files import config_error, write_config

SCALE = Fraction(4096, 360)
NAMES = ("base", "shoulder", "elbow", "wrist", "hand", "plier")


def _error(tmp_path: Path, text: str) -> str:
    """``config_error``'s message with the file's name it starts with."""
    return f"{tmp_path / 'arm.toml'}: {config_error(tmp_path, text)}"


# -- defaults ----------------------------------------------------------------


def test_no_file_gives_the_defaults() -> None:
    config = load_config(None)
    assert config is DEFAULT_CONFIG
    assert config.arm == DEFAULT_ARM
    assert config.robot == "sim"


def test_the_defaults() -> None:
    for motor in Motor:
        spec = DEFAULT_ARM[motor]
        assert spec.name == NAMES[motor]
        assert spec.interval == Fraction(1, 1000)
        assert spec.interval_ns(Decimal(1)) == 1_000_000
        assert spec.halfsteps_per_degree == (0 if motor is Motor.PLIER else SCALE)
    assert not DEFAULT_ARM[Motor.PLIER].has_degrees


def test_an_empty_file_keeps_every_default(tmp_path: Path) -> None:
    config = load_config(write_config(tmp_path, "# nothing here\n"))
    assert config.arm == DEFAULT_ARM
    assert config.robot == "sim"
    assert config.source == str(tmp_path / "arm.toml")


def test_an_empty_motor_table_keeps_its_defaults(tmp_path: Path) -> None:
    assert load_config(write_config(tmp_path, "[motor.3]\n")).arm == DEFAULT_ARM


# -- each key ------------------------------------------------------------------


def test_each_motor_key_and_only_that_key_changes(tmp_path: Path) -> None:
    config = load_config(
        write_config(
            tmp_path,
            'robot = "sim"\n'
            "[motor.0]\n"
            'name = "turntable"\n'
            "[motor.2]\n"
            "interval = 0.0025\n"
            "[motor.5]\n"
            "halfsteps_per_degree = 2\n",
        )
    )
    arm = config.arm
    assert (arm[Motor.BASE].name, arm[Motor.BASE].interval) == ("turntable", Fraction(1, 1000))
    assert arm[Motor.BASE].halfsteps_per_degree == SCALE
    assert (arm[Motor.ELBOW].name, arm[Motor.ELBOW].interval) == ("elbow", Fraction(1, 400))
    assert arm[Motor.ELBOW].halfsteps_per_degree == SCALE
    assert arm[Motor.PLIER].halfsteps_per_degree == 2
    assert arm[Motor.PLIER].interval == Fraction(1, 1000)
    for motor in (Motor.SHOULDER, Motor.WRIST, Motor.HAND):
        assert arm[motor] == DEFAULT_ARM[motor]
    # The degree scale is what makes unit D valid for a motor.
    parse("5,L,D,10,1", arm)


def test_a_zero_degree_scale_makes_unit_d_an_error(tmp_path: Path) -> None:
    arm = load_config(write_config(tmp_path, "[motor.1]\nhalfsteps_per_degree = 0\n")).arm
    assert not arm[Motor.SHOULDER].has_degrees
    parse("0,L,D,10,1", arm)
    with pytest.raises(Exception, match="degree scale"):
        parse("1,L,D,10,1", arm)


@pytest.mark.parametrize(
    ("text", "interval", "period", "interval_ns"),
    [
        ("0.0003", Fraction(3, 10_000), "1", 300_000),
        ("0.0003", Fraction(3, 10_000), "1.5", 450_000),
        ("1e-3", Fraction(1, 1000), "1", 1_000_000),
        ("0.1", Fraction(1, 10), "3", 300_000_000),
        ("1", Fraction(1), "1", 1_000_000_000),  # an integer is a number too
        ("0.000001", Fraction(1, 10**6), "1", 1000),
        ("3600", Fraction(3600), "1", 3600 * 10**9),
    ],
)
def test_numbers_are_read_exactly(
    tmp_path: Path, text: str, interval: Fraction, period: str, interval_ns: int
) -> None:
    spec = load_config(write_config(tmp_path, f"[motor.4]\ninterval = {text}\n")).arm[Motor.HAND]
    assert spec.interval == interval  # a float would not be: Fraction(0.0003) != 3/10000
    assert spec.interval_ns(Decimal(period)) == interval_ns


def test_a_degree_scale_is_read_exactly(tmp_path: Path) -> None:
    spec = load_config(write_config(tmp_path, "[motor.0]\nhalfsteps_per_degree = 11.3778\n")).arm[0]
    assert spec.halfsteps_per_degree == Fraction(113_778, 10_000)


# -- errors ----------------------------------------------------------------------


def test_an_unknown_top_level_key(tmp_path: Path) -> None:
    message = _error(tmp_path, "speed = 3\n")
    assert ": speed: unknown key" in message


def test_an_unknown_key_in_a_motor_table(tmp_path: Path) -> None:
    message = _error(tmp_path, "[motor.0]\ninterval = 0.002\nspeed = 3\n")
    assert ": motor.0.speed: unknown key" in message
    assert "interval" in message  # says which keys there are


@pytest.mark.parametrize("key", ["6", "A", "-1", "base", "00"])
def test_a_motor_that_does_not_exist(tmp_path: Path, key: str) -> None:
    message = _error(tmp_path, f'[motor."{key}"]\ninterval = 0.002\n')
    assert f": motor.{key}: no such motor" in message


def test_motor_must_be_a_table_of_tables(tmp_path: Path) -> None:
    assert ": motor: must be a table" in _error(tmp_path, "motor = 5\n")
    assert ": motor.0: must be a table" in _error(tmp_path, "[motor]\n0 = 5\n")


@pytest.mark.parametrize(
    ("body", "key", "reason"),
    [
        # The wrong type:
        ("interval = true", "interval", "must be a number of seconds per half-step, got true"),
        ('interval = "0.001"', "interval", "must be a number of seconds per half-step"),
        ("interval = [0.001]", "interval", "must be a number of seconds per half-step"),
        ("halfsteps_per_degree = false", "halfsteps_per_degree", "must be a number"),
        ('halfsteps_per_degree = "11"', "halfsteps_per_degree", "must be a number"),
        ("name = 5", "name", "must be 1 to 40 printable ASCII characters"),
        ("name = true", "name", "must be 1 to 40 printable ASCII characters"),
        # Out of range:
        ("interval = 0", "interval", "must be between"),
        ("interval = -0.001", "interval", "must be between"),
        ("interval = 0.0000009", "interval", "must be between"),
        ("interval = 3600.001", "interval", "must be between"),
        ("interval = inf", "interval", "must be a finite number"),
        ("interval = nan", "interval", "must be a finite number"),
        ("halfsteps_per_degree = -1", "halfsteps_per_degree", "must be between"),
        ("halfsteps_per_degree = 1000001", "halfsteps_per_degree", "must be between"),
        ("halfsteps_per_degree = -inf", "halfsteps_per_degree", "must be a finite"),
        ('name = ""', "name", "must be 1 to 40 printable ASCII characters"),
        (f'name = "{"x" * 41}"', "name", "must be 1 to 40 printable ASCII characters"),
        # A name shows inside reply lines: a newline would split a reply in two.
        ('name = "pl\\nier"', "name", "must be 1 to 40 printable ASCII characters"),
        ('name = "plier\\t"', "name", "must be 1 to 40 printable ASCII characters"),
        ('name = " plier"', "name", "must be 1 to 40 printable ASCII characters"),
    ],
)
def test_a_bad_motor_value(tmp_path: Path, body: str, key: str, reason: str) -> None:
    message = _error(tmp_path, f"[motor.3]\n{body}\n")
    assert f": motor.3.{key}: {reason}" in message


def test_an_out_of_range_value_is_shown(tmp_path: Path) -> None:
    message = _error(tmp_path, "[motor.3]\ninterval = 3601\n")
    assert message.endswith("got 3601")


def test_the_limits_themselves_are_allowed(tmp_path: Path) -> None:
    arm = load_config(
        write_config(
            tmp_path,
            f'[motor.0]\ninterval = 0.000001\nhalfsteps_per_degree = 1000000\nname = "{"n" * 40}"\n'
            "[motor.1]\ninterval = 3600\nhalfsteps_per_degree = 0\n",
        )
    ).arm
    assert arm[0].interval == Fraction(1, 10**6)
    assert arm[0].halfsteps_per_degree == 10**6
    assert arm[1].interval == 3600


def test_an_unknown_robot(tmp_path: Path) -> None:
    message = _error(tmp_path, 'robot = "teleport"\n')
    assert ": robot: must be one of" in message
    assert '"teleport"' in message


def test_invalid_toml(tmp_path: Path) -> None:
    message = _error(tmp_path, "[motor.0\ninterval = 0.001\n")
    assert "not valid TOML" in message
    assert "line 1" in message


def test_a_key_given_twice_is_invalid_toml(tmp_path: Path) -> None:
    assert "not valid TOML" in _error(tmp_path, "[motor.0]\ninterval = 0.001\ninterval = 0.002\n")


def test_a_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nowhere.toml"
    with pytest.raises(ConfigError) as caught:
        load_config(path)
    assert str(caught.value) == f"{path}: cannot read it: No such file or directory"


def test_a_directory_is_not_a_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read it"):
        load_config(tmp_path)


def test_a_file_that_is_not_utf8(tmp_path: Path) -> None:
    path = tmp_path / "arm.toml"
    path.write_bytes(b'[motor.0]\nname = "\xff"\n')
    with pytest.raises(ConfigError) as caught:
        load_config(path)
    assert str(caught.value) == f"{path}: not valid TOML: not UTF-8 text (byte 19)"


# -- [timing] ------------------------------------------------------------------


@pytest.mark.parametrize("value", ['"process"', '"thread"', "1"])
def test_an_old_file_naming_the_step_clock_is_told_to_remove_it(tmp_path: Path, value: str) -> None:
    message = _error(tmp_path, f"[timing]\nclock = {value}\n")
    assert message.endswith(
        ": timing.clock: no longer a setting: the robot driver always runs in a step "
        "process of its own (the step thread is gone since 0.2); remove the key"
    )


def test_an_old_file_naming_the_switch_interval_is_told_to_remove_it(tmp_path: Path) -> None:
    message = _error(tmp_path, '[timing]\nrealtime = "off"\nswitch_interval_us = 100\n')
    assert message.endswith(
        ": timing.switch_interval_us: no longer a setting: it tuned the step thread, which "
        "is gone since 0.2; remove the key"
    )


def test_timing_keys_are_named_when_unknown(tmp_path: Path) -> None:
    message = _error(tmp_path, "[timing]\nclocks = 1\n")
    assert message.endswith(
        ": timing.clocks: unknown key; known keys are realtime, priority, spin_us, lead_ms"
    )


@pytest.mark.parametrize(("value", "lead_ns"), [("0", 0), ("2.5", 2_500_000), ("1000", 10**9)])
def test_the_lead_is_given_in_milliseconds(tmp_path: Path, value: str, lead_ns: int) -> None:
    config = load_config(write_config(tmp_path, f"[timing]\nlead_ms = {value}\n"))
    assert config.timing.lead_ns == lead_ns


@pytest.mark.parametrize(
    ("value", "says"),
    [
        ("-1", "must be between 0 and 1000 milliseconds, got -1"),
        ("1000.5", "must be between 0 and 1000 milliseconds, got 1000.5"),
        ('"3"', 'must be a number of milliseconds, got "3"'),
        ("true", "must be a number of milliseconds, got true"),
        ("nan", "must be a finite number, got NaN"),  # it once crashed the comparison
    ],
)
def test_a_bad_lead_is_refused(tmp_path: Path, value: str, says: str) -> None:
    message = _error(tmp_path, f"[timing]\nlead_ms = {value}\n")
    assert message.endswith(f": timing.lead_ms: {says}")


def _serve_choices() -> dict[str, tuple[str, ...]]:
    (commands,) = (a for a in build_parser("serve")._actions if a.dest == "command")
    serve = commands.choices["serve"]
    return {a.dest: tuple(a.choices) for a in serve._actions if a.choices}


@pytest.mark.parametrize(("option", "key", "words"), [("realtime", "realtime", RealtimeMode)])
def test_serve_offers_the_words_the_file_accepts(option: str, key: str, words: Any) -> None:
    # One set for both: the file's check and serve's choices= come from the enum.
    assert _serve_choices()[option] == values(words)
    for word in values(words):
        assert getattr(parse_config({"timing": {key: word}}).timing, key) is words(word)


def test_serve_offers_the_registered_robots() -> None:
    assert _serve_choices()["robot"] == ROBOT_NAMES


def test_timing_defaults() -> None:
    timing = DEFAULT_CONFIG.timing
    assert (timing.realtime, timing.priority, timing.spin_us, timing.lead_ns) == (
        RealtimeMode.AUTO,
        50,
        60,
        0,
    )


@pytest.mark.parametrize(
    ("toml", "says"),
    [
        ("[server]\nport = true\n", "server.port: must be a whole number, got true"),
        ('[server]\nport = "7600"\n', 'server.port: must be a whole number, got "7600"'),
        ("[server]\nport = [7600]\n", "server.port: must be a whole number, got [7600]"),
        ("[server]\nport = 1.5\n", "server.port: must be a whole number, got 1.5"),
        ("[server]\nport = {a = 1}\n", "server.port: must be a whole number, got { a = 1 }"),
        ("[server]\nhost = false\n", "server.host: must be a host name or address, got false"),
        ("[http]\nenabled = 1979-05-27\n", "http.enabled: must be true or false, got 1979-05-27"),
        ('robot = "a\\tb"\n', 'robot: must be one of sim, gpio, klipper, avr, got "a\\u0009b"'),
    ],
)
def test_errors_quote_the_value_as_the_file_writes_it(tmp_path: Path, toml: str, says: str) -> None:
    assert says in _error(tmp_path, toml)  # TOML's true and "text", not Python's True and 'text'
