"""Home Assistant's MQTT device discovery (docs/mqtt.md, section 4).

One retained message, ``{discovery_prefix}/device/{instance}/config``, says
what the arm is: the device (``dev``), who made the message (``o``), and its
components (``cmps``), keyed by an id unique to the arm. Home Assistant reads
the abbreviated keys of its own documentation (``dev``, ``o``, ``cmps``,
``p``), which are what this module writes. An empty retained payload on the
same topic removes the device.
"""

from __future__ import annotations

import json
from fractions import Fraction
from typing import Any

from halfstep.mqtt.topics import FALSE, OFFLINE, ONLINE, TRUE, Topics

# STOP ALL (docs/protocol.md, section 2.4): the button's payload, a line the
# bridge takes like any other command.
STOP_ALL = "C!W!A,N,H,0,1"


def config_topic(discovery_prefix: str, instance: str) -> str:
    return f"{discovery_prefix}/device/{instance}/config"


def device_config(
    topics: Topics,
    motors: tuple[str, ...],
    version: str,
    panel: str | None,
    qos: int,
    *,
    scales: tuple[Fraction, ...] = (),
) -> dict[str, Any]:
    """The device's discovery payload, as a dict (``json.dumps`` it to send).

    A sensor for each motor's counter, and for its position in degrees where
    ``scales`` (its ``halfsteps_per_degree``) is not 0.
    """
    instance = topics.instance
    device: dict[str, Any] = {
        "ids": [f"halfstep_{instance}"],
        "name": f"halfstep {instance}",
        "mf": "halfstep",
        "mdl": "six-motor stepper arm",
        "sw": version,
    }
    if panel is not None:
        device["cu"] = panel  # configuration_url: the arm's own panel
    components: dict[str, dict[str, Any]] = {}
    for motor, name in enumerate(motors):
        components[f"{instance}_motor{motor}_counter"] = {
            "p": "sensor",
            "name": f"{name} counter",
            "unique_id": f"halfstep_{instance}_motor{motor}_counter",
            "state_topic": topics.motor(motor, "counter"),
            "unit_of_measurement": "half-steps",
            "state_class": "measurement",
            "icon": "mdi:axis-arrow",
        }
        if motor < len(scales) and scales[motor]:
            components[f"{instance}_motor{motor}_position"] = {
                "p": "sensor",
                "name": f"{name} position",
                "unique_id": f"halfstep_{instance}_motor{motor}_position",
                "state_topic": topics.motor(motor, "position"),
                "unit_of_measurement": "°",
                "state_class": "measurement",
                "icon": "mdi:angle-acute",
            }
    components[f"{instance}_moving"] = {
        "p": "binary_sensor",
        "name": "moving",
        "unique_id": f"halfstep_{instance}_moving",
        "state_topic": topics.moving,
        "payload_on": TRUE,
        "payload_off": FALSE,
        "device_class": "moving",
    }
    components[f"{instance}_fault"] = {
        "p": "sensor",
        "name": "fault",
        "unique_id": f"halfstep_{instance}_fault",
        "state_topic": topics.fault,
        "icon": "mdi:alert",
    }
    components[f"{instance}_stop_all"] = {
        "p": "button",
        "name": "STOP ALL",
        "unique_id": f"halfstep_{instance}_stop_all",
        "command_topic": topics.command,
        "payload_press": STOP_ALL,
        "icon": "mdi:stop-circle",
    }
    return {
        "dev": device,
        "o": {"name": "halfstep", "sw": version},
        "cmps": components,
        "availability_topic": topics.availability,
        "payload_available": ONLINE,
        "payload_not_available": OFFLINE,
        "qos": qos,
    }


def device_payload(config: dict[str, Any]) -> str:
    """``device_config``'s payload as the retained message: compact JSON."""
    return json.dumps(config, separators=(",", ":"), ensure_ascii=False)
