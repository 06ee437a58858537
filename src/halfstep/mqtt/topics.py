"""The bridge's topics and what each one holds (docs/mqtt.md, section 2).

Pure: names and payloads, no client. Every topic of an arm is under
``{prefix}/{instance}/``; the state topics are retained, so a subscriber that
comes later gets the last value at once. A motor's topics are
``motor/{n}/{field}``: ``counter`` and ``moving``, and ``position`` (in
degrees) for a motor with ``halfsteps_per_degree``; ``homed`` and
``uncertain`` (decisions.md 9: homed on its switch or by ``HOME HERE``; its
position an estimate after a fault).
``state_payloads`` gives every state topic's payload; the bridge publishes
those that differ from what it last published.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from fractions import Fraction

# The values a flag topic holds (Home Assistant's binary sensors read the same words).
TRUE = "true"
FALSE = "false"
# The fault topic at no fault: an empty retained payload would delete the topic.
NO_FAULT = "none"
ONLINE = "online"
OFFLINE = "offline"
# Degrees are rounded as the panel rounds them: a half-step of the default
# motor is 0.088 degrees, so three places say everything the counter says.
DEGREE_PLACES = 3


@dataclass(frozen=True, slots=True)
class ArmState:
    """What the bridge publishes about the arm at one instant."""

    counters: tuple[int, ...]
    moving: tuple[bool, ...]  # the motor has a run: it is stepping
    chain_length: int  # the current set, if any, and the sets queued after it
    fault: str | None
    homed: tuple[bool, ...] = ()  # per motor; () publishes no homed topics
    uncertain: tuple[bool, ...] = ()  # per motor: its position is an estimate

    @property
    def any_moving(self) -> bool:
        return any(self.moving)


class _Under:
    """A topic of the arm: ``{prefix}/{instance}/{path}``."""

    def __init__(self, path: str) -> None:
        self.path = path

    def __get__(self, topics: Topics, owner: type[Topics]) -> str:
        return f"{topics.base}/{self.path}"


@dataclass(frozen=True, slots=True)
class Topics:
    """The topic names of one arm."""

    prefix: str
    instance: str

    command = _Under("command")
    reply = _Under("reply")
    availability = _Under("availability")
    info = _Under("info")
    moving = _Under("moving")
    fault = _Under("fault")
    chain_length = _Under("chain/length")

    @property
    def base(self) -> str:
        return f"{self.prefix}/{self.instance}"

    def motor(self, motor: int, field: str) -> str:
        return f"{self.base}/motor/{motor}/{field}"


def flag(value: bool) -> str:
    return TRUE if value else FALSE


def state_payloads(
    topics: Topics, state: ArmState, scales: tuple[Fraction, ...] = ()
) -> dict[str, str]:
    """Every state topic and its payload (text, UTF-8 on the wire).

    ``scales`` are the motors' ``halfsteps_per_degree`` (0: none, no ``position``).
    """
    payloads = {
        topics.moving: flag(state.any_moving),
        topics.fault: state.fault or NO_FAULT,
        topics.chain_length: str(state.chain_length),
    }
    for motor, (counter, moving) in enumerate(zip(state.counters, state.moving, strict=True)):
        payloads[topics.motor(motor, "counter")] = str(counter)
        payloads[topics.motor(motor, "moving")] = flag(moving)
        scale = scales[motor] if motor < len(scales) else 0
        if scale:
            degrees = round(float(counter / scale), DEGREE_PLACES)
            payloads[topics.motor(motor, "position")] = f"{degrees:g}"
        if motor < len(state.homed):
            payloads[topics.motor(motor, "homed")] = flag(state.homed[motor])
        if motor < len(state.uncertain):
            payloads[topics.motor(motor, "uncertain")] = flag(state.uncertain[motor])
    return payloads


def info_payload(  # noqa: PLR0917  (each is one field of the JSON)
    instance: str,
    robot: str,
    version: str,
    motors: tuple[str, ...],
    tcp: str,
    panel: str | None,
) -> str:
    """``{prefix}/{instance}/info``: what a fleet view shows of an arm, JSON."""
    return json.dumps(
        {
            "instance": instance,
            "robot": robot,
            "version": version,
            "motors": list(motors),
            "tcp": tcp,
            "panel": panel,
        },
        separators=(",", ":"),
    )


def instance_of(topic: str, prefix: str) -> tuple[str, str] | None:
    """``(instance, rest)`` of a topic under ``prefix``, or ``None``."""
    head = prefix + "/"
    if not topic.startswith(head):
        return None
    instance, _, rest = topic[len(head) :].partition("/")
    if not instance or not rest:
        return None
    return instance, rest
