"""What a status message says (docs/web.md, "Status messages").

``take_sample`` runs on the step clock's engine (through the backend's
``call``) and only copies what it needs: counters, positions and which
motors are homed (decisions.md 9), the views of the
current set and the first queued sets, which motors have a run, the fault.
Turning that into the JSON message happens outside the step clock, in
``status_body``. The body leaves out the time on purpose: two bodies compare
equal exactly when a frontend would draw the same thing, which is how the
stream knows an idle arm has nothing new to say.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from halfstep.engine.views import QueuedView, SessionView, SetView
from halfstep.protocol.arm import ArmSpec
from halfstep.protocol.formatter import format_instruction, format_set
from halfstep.protocol.model import MOTORS

# Queued sets a status message spells out; the rest are only counted. Enough
# to show what comes next; a frontend that needs them all can keep its own.
QUEUED_SHOWN = 20

# Degrees are rounded for display: a half-step of the default motor is 0.088
# degrees, so three places say everything the counter says.
_DEGREE_PLACES = 3


@dataclass(frozen=True, slots=True)
class Sample:
    """The engine's state at one instant, copied under the lock."""

    now_ns: int
    counters: tuple[int, ...]
    running: tuple[bool, ...]  # the motor has a run: it is stepping
    current: SetView | None
    queue_length: int
    queued: tuple[QueuedView, ...]
    fault: str | None
    positions: tuple[int, ...] = (0,) * len(MOTORS)  # decisions.md 9
    homed: tuple[bool, ...] = (False,) * len(MOTORS)
    homing: bool = False  # a HOME is under way

    @property
    def moving(self) -> bool:
        return any(self.running)


def take_sample(session: SessionView, now_ns: int) -> Sample:
    """For ``StepClock.call``: a copy of what the status shows."""
    engine = session.engine
    return Sample(
        now_ns,
        engine.counters(),
        tuple(run is not None for run in engine.plan()),
        engine.current_set(),
        engine.queue_length,
        engine.queued_sets(QUEUED_SHOWN),
        session.fault,
        engine.positions(),
        engine.homed(),
        session.homing,
    )


def status_body(sample: Sample, arm: ArmSpec) -> dict[str, Any]:
    """The status message without its ``type``, ``seq`` and time fields."""
    motors = []
    for motor, counter, running in zip(MOTORS, sample.counters, sample.running, strict=True):
        spec = arm[motor]
        scale = spec.halfsteps_per_degree
        position = sample.positions[motor]
        motors.append(
            {
                "motor": motor.value,
                "name": spec.name,
                "counter": counter,
                "degrees": round(float(counter / scale), _DEGREE_PLACES) if scale else None,
                "halfsteps_per_degree": float(scale) if scale else None,
                "running": running,
                "position": position,
                "position_degrees": (
                    round(float(position / scale), _DEGREE_PLACES) if scale else None
                ),
                "homed": sample.homed[motor],
                "uncertain": False,  # marked after faults: a later change (issue 22)
                "min": spec.min,
                "max": spec.max,
                # Whether min and max hold now: once homed, or always.
                "limits_hold": spec.has_limits and (sample.homed[motor] or spec.limits_always),
                "switch": spec.home is not None,  # it can home on a switch (HOME N)
            }
        )
    current = None
    if sample.current is not None:
        current = {
            "index": sample.current.index,
            "wait_mode": sample.current.wait_mode.value,
            "instructions": [
                {
                    "motor": view.motor.value,
                    "text": format_instruction(view.instruction),
                    "state": "ended" if view.ended else "running",
                }
                for view in sorted(sample.current.instructions, key=lambda v: v.motor)
            ],
        }
    return {
        "idle": sample.current is None,
        "moving": sample.moving,
        "fault": sample.fault,
        "homing": sample.homing,
        "motors": motors,
        "current": current,
        "queue_length": sample.queue_length,
        "queued": [
            {
                "index": queued.index,
                "wait_mode": queued.wait_mode.value,
                "text": format_set(queued.instruction_set),
            }
            for queued in sample.queued
        ],
    }
