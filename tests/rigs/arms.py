"""Arms for the property tests: the default arm with ramps and soft limits on some motors."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from fractions import Fraction

from halfstep.protocol.arm import DEFAULT_ARM, ArmSpec

Bounds = tuple[int | None, int | None]


def limited_arm(
    accels: Sequence[int | None],
    bounds: Sequence[Bounds],
    always: Sequence[bool] | None = None,
) -> ArmSpec:
    """``DEFAULT_ARM`` with the first motors' ``accel`` (``None``: no ramps)
    and ``(min, max)``, one of each a motor (the rest as they are); the
    limits hold always, or (``always`` False) once homed."""
    keeps = [True] * len(accels) if always is None else always
    specs = list(DEFAULT_ARM.motors)
    for motor, (accel, (low, high), keep) in enumerate(zip(accels, bounds, keeps, strict=True)):
        specs[motor] = replace(
            specs[motor],
            accel=None if accel is None else Fraction(accel),
            min=low,
            max=high,
            limits_always=keep,
        )
    return ArmSpec(tuple(specs))
