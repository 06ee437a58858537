"""``[motor.N] min``, ``max``, ``limits`` and ``home_position`` (docs/configuration.md 2.2)."""

from __future__ import annotations

from pathlib import Path

import pytest

from halfstep.config import load_config
from halfstep.protocol.model import Motor

from .files import config_error, write_config


def test_no_limits_by_default() -> None:
    for spec in load_config(None).arm.motors:
        assert (spec.min, spec.max, spec.limits_always, spec.home_position) == (
            None,
            None,
            False,
            0,
        )
        assert not spec.has_limits


def test_the_keys_are_read(tmp_path: Path) -> None:
    text = '[motor.1]\nmin = -1200\nmax = 500\nlimits = "always"\nhome_position = -3\n'
    arm = load_config(write_config(tmp_path, text)).arm
    spec = arm[Motor.SHOULDER]
    assert (spec.min, spec.max, spec.limits_always, spec.home_position) == (-1200, 500, True, -3)
    assert arm[Motor.BASE].min is None


def test_one_bound_is_enough_and_min_may_equal_max(tmp_path: Path) -> None:
    arm = load_config(
        write_config(tmp_path, "[motor.2]\nmax = 0\n[motor.3]\nmin = 0\nmax = 0\n")
    ).arm
    assert (arm[Motor.ELBOW].min, arm[Motor.ELBOW].max) == (None, 0)
    assert (arm[Motor.WRIST].min, arm[Motor.WRIST].max) == (0, 0)
    assert not arm[Motor.ELBOW].limits_always


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ("min = 10\nmax = 5", "motor.1.min: must not be above max (5), got 10"),
        ("max = 1.5", "motor.1.max: must be a whole number of half-steps (a position), got 1.5"),
        ('min = "3"', 'motor.1.min: must be a whole number of half-steps (a position), got "3"'),
        ("max = true", "motor.1.max: must be a whole number of half-steps (a position), got true"),
        (
            "max = 1000000000001",
            "motor.1.max: must be between -1000000000000 and 1000000000000 "
            "half-steps (a position), got 1000000000001",
        ),
        ('limits = "never"', 'motor.1.limits: must be one of homed, always, got "never"'),
        ("limits = true", "motor.1.limits: must be one of homed, always, got true"),
        (
            "min = 100",
            "motor.1.home_position: must be within min and max (HOME HERE sets it), "
            "got 0 (the default)",
        ),
        (
            "max = 10\nhome_position = 11",
            "motor.1.home_position: must be within min and max (HOME HERE sets it), got 11",
        ),
        (
            "home_position = 0.5",
            "motor.1.home_position: must be a whole number of half-steps (a position), got 0.5",
        ),
    ],
)
def test_a_bad_value_names_the_file_and_the_key(tmp_path: Path, body: str, message: str) -> None:
    assert config_error(tmp_path, f"[motor.1]\n{body}\n") == message
