"""``[avr]``: the avr robot's configuration, checked at start-up (halfstep.config.avr)."""

from __future__ import annotations

import pytest

from halfstep.config.avr import AvrSettings, parse_avr
from halfstep.config.drivers import DRIVER_TABLES, ROBOT_NAMES
from halfstep.errors import ConfigError
from halfstep.robots.avr.link import PROTOCOL, protocol_mismatch
from halfstep.robots.registry import make_robot


def test_defaults() -> None:
    settings = parse_avr({"serial": "/dev/ttyACM0"}, "arm.toml", required=True)
    assert settings == AvrSettings("/dev/ttyACM0")
    assert settings.max_error_ns == 1000  # a constant rate's steps, either way
    assert settings.ramp_error_ns == 25_000  # a ramp's: never late, at most 25 us early
    assert settings.baud == 250_000
    assert settings.deadman_ns == 500_000_000
    assert settings.idle_ns == 1_000_000_000


def test_every_key() -> None:
    table = {
        "serial": "/dev/ttyUSB0",
        "baud": 1_000_000,
        "lead_ms": 20,
        "queue_ms": 100,
        "deadman_ms": 300,
        "idle_ms": 0,
        "max_error_us": 2,
        "connect_timeout_s": 3,
    }
    settings = parse_avr(table, "arm.toml", required=True)
    assert settings == AvrSettings(
        "/dev/ttyUSB0",
        baud=1_000_000,
        lead_ns=20_000_000,
        queue_ns=100_000_000,
        deadman_ns=300_000_000,
        max_error_ns=2000,
        ramp_error_ns=2000,  # one value in the file sets both bounds
        connect_timeout_ns=3_000_000_000,
        idle_ns=0,
    )


@pytest.mark.parametrize(
    ("table", "words"),
    [
        (None, r'robot = "avr" needs an \[avr\] table'),
        ({}, "serial"),
        ({"serial": "/dev/x", "sreial": 1}, "sreial"),
        ({"serial": "/dev/x", "baud": 300}, "baud"),
        ({"serial": "/dev/x", "queue_ms": 400, "deadman_ms": 300}, "at least queue_ms"),
        ({"serial": "/dev/x", "idle_ms": -1}, "idle_ms"),
        ({"serial": "/dev/x", "max_error_us": -1}, "max_error_us"),
        ({"serial": "/dev/x", "max_error_us": 5000}, "max_error_us"),
        ({"serial": "/dev/x", "max_error_us": "25"}, "max_error_us"),
    ],
)
def test_mistakes_say_the_key(table: object, words: str) -> None:
    with pytest.raises(ConfigError, match=words):
        parse_avr(table, "arm.toml", required=True)


def test_absent_and_not_chosen_is_nothing() -> None:
    assert parse_avr(None, "arm.toml", required=False) is None


def test_registered() -> None:
    assert "avr" in ROBOT_NAMES
    assert "avr" in DRIVER_TABLES
    robot = make_robot("avr", None, AvrSettings("/dev/null"))
    assert robot.name == "avr"
    assert robot.lead_ns == 10_000_000


@pytest.mark.parametrize("version", ["halfstep-avr 2", "halfstep-avr", None, 3])
def test_an_older_firmware_is_refused_naming_the_flash(version: object) -> None:
    why = protocol_mismatch(version, "/dev/ttyACM0")
    assert why is not None
    assert "halfstep firmware flash" in why and "/dev/ttyACM0" in why
    assert f"halfstep-avr {PROTOCOL}" in why


def test_this_firmware_is_taken() -> None:
    assert protocol_mismatch(f"halfstep-avr {PROTOCOL}", "/dev/ttyACM0") is None
