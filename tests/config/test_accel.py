"""``[motor.N] accel`` (decisions.md 8): ramps per motor, checked like every key."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import pytest

from halfstep.config import Config, load_config
from halfstep.errors import ConfigError
from halfstep.protocol.arm import DEFAULT_ARM
from halfstep.protocol.model import MOTORS, Motor

from .files import write_config


def _load(tmp_path: Path, text: str) -> Config:
    return load_config(write_config(tmp_path, text))


def test_no_accel_means_no_ramps(tmp_path: Path) -> None:
    arm = _load(tmp_path, "[motor.1]\nname = 'x'\n").arm
    assert all(arm[m].accel is None and not arm[m].ramped for m in MOTORS)
    assert all(spec.accel is None for spec in DEFAULT_ARM.motors)


def test_accel_is_exact_and_per_motor(tmp_path: Path) -> None:
    text = "[motor.0]\naccel = 2000\n[motor.2]\naccel = 1500.5\n[motor.3]\naccel = 0\n"
    arm = _load(tmp_path, text).arm
    assert arm[Motor.BASE].accel == Fraction(2000)
    assert arm[Motor.ELBOW].accel == Fraction(3001, 2)
    assert arm[Motor.WRIST].accel is None  # 0: no ramps
    assert arm[Motor.SHOULDER].accel is None
    assert arm[Motor.BASE].ramped and not arm[Motor.WRIST].ramped


@pytest.mark.parametrize(
    ("value", "reason"),
    [
        ("-1", "must be between 0 and 1000000000 half-steps per second squared (0: no ramps)"),
        ("1000000001", "must be between 0 and 1000000000"),
        ("inf", "must be a finite number"),
        ("nan", "must be a finite number"),
        ('"2000"', "must be a number of half-steps per second squared"),
        ("true", "must be a number of half-steps per second squared"),
        ("[2000]", "must be a number"),
    ],
)
def test_a_bad_accel_names_the_key(tmp_path: Path, value: str, reason: str) -> None:
    path = tmp_path / "arm.toml"
    path.write_text(f"[motor.4]\naccel = {value}\n", encoding="utf-8")
    with pytest.raises(ConfigError) as caught:
        load_config(path)
    message = str(caught.value)
    assert f"{path}: motor.4.accel: {reason}" in message
