"""Home Assistant discovery: the retained device config, against docs/mqtt.md section 4."""

from __future__ import annotations

import json
import time
from fractions import Fraction
from pathlib import Path
from typing import Any, cast

from halfstep.mqtt.discovery import STOP_ALL, device_config
from halfstep.mqtt.topics import Topics
from halfstep.protocol.arm import ArmSpec

from .broker import Broker, Peer
from .conftest import bridged

# The schema docs/mqtt.md documents: each key, and what it must hold.
DEVICE_KEYS = {"ids", "name", "mf", "mdl", "sw"}
SENSOR = {"p", "name", "unique_id", "state_topic"}
PLATFORMS = {"sensor", "binary_sensor", "button"}


def check_schema(config: dict[str, object], instance: str) -> None:
    assert set(config) == {
        "dev", "o", "cmps", "availability_topic", "payload_available",
        "payload_not_available", "qos",
    }  # fmt: skip
    device = config["dev"]
    assert isinstance(device, dict) and set(device) >= DEVICE_KEYS
    assert device["ids"] == [f"halfstep_{instance}"]
    assert config["o"] == {"name": "halfstep", "sw": device["sw"]}
    assert config["availability_topic"] == f"halfstep/{instance}/availability"
    assert (config["payload_available"], config["payload_not_available"]) == ("online", "offline")
    components = config["cmps"]
    assert isinstance(components, dict)
    ids = [c["unique_id"] for c in components.values()]
    assert len(set(ids)) == len(ids)
    for component in components.values():
        assert component["p"] in PLATFORMS
        if component["p"] == "button":
            assert component["command_topic"] == f"halfstep/{instance}/command"
            assert component["payload_press"] == STOP_ALL
        else:
            assert set(component) >= SENSOR
    counters = [c for c in components.values() if c.get("state_topic", "").endswith("/counter")]
    assert [c["state_topic"] for c in counters] == [
        f"halfstep/{instance}/motor/{n}/counter" for n in range(6)
    ]


ROOT = Path(__file__).resolve().parents[2]


def documented_payload() -> dict[str, Any]:
    """The JSON block of docs/mqtt.md's Home Assistant section."""
    text = (ROOT / "docs" / "mqtt.md").read_text(encoding="utf-8")
    section = text[text.index("## 4. Home Assistant") : text.index("## 5. ")]
    block = section[section.index("```json\n") + 8 :]
    return cast(dict[str, Any], json.loads(block[: block.index("```")]))


def test_the_payload_is_the_one_docs_mqtt_md_shows() -> None:
    arm = ArmSpec()
    real = device_config(
        Topics("halfstep", "arm1"),
        tuple(motor.name for motor in arm.motors),
        "0.1.0",  # the page's example
        "http://192.168.1.20:7601/",
        1,
        scales=tuple(motor.halfsteps_per_degree for motor in arm.motors),
    )
    shown = documented_payload()
    # The page leaves motors 1 to 5 out; everything it shows is exactly so.
    assert {k: v for k, v in real.items() if k != "cmps"} == {
        k: v for k, v in shown.items() if k != "cmps"
    }
    for key, component in shown["cmps"].items():
        assert real["cmps"][key] == component
    left_out = set(real["cmps"]) - set(shown["cmps"])
    assert left_out == {f"arm1_motor{n}_counter" for n in range(1, 6)} | {
        f"arm1_motor{n}_position" for n in range(1, 5)
    }
    check_schema(real, "arm1")


def test_the_payload_follows_the_documented_schema() -> None:
    names = ("base", "shoulder", "elbow", "wrist", "hand", "plier")
    scales = (Fraction(4096, 360),) * 5 + (Fraction(0),)
    config = device_config(Topics("halfstep", "arm9"), names, "0.1.0", None, 1, scales=scales)
    check_schema(config, "arm9")
    positions = [
        c for c in config["cmps"].values() if c.get("state_topic", "").endswith("/position")
    ]
    assert [c["state_topic"] for c in positions] == [
        f"halfstep/arm9/motor/{n}/position" for n in range(5)
    ]  # not the plier's: it has no halfsteps_per_degree
    assert {c["unit_of_measurement"] for c in positions} == {"°"}
    assert "cu" not in config["dev"]
    with_panel = device_config(Topics("halfstep", "arm9"), names, "0.1.0", "http://a:7601/", 1)
    assert with_panel["dev"]["cu"] == "http://a:7601/"


def test_serve_publishes_it_retained_and_its_button_stops_every_motor(
    tmp_path: Path, broker: Broker, peer: Peer
) -> None:
    serve = bridged(tmp_path, broker, "ha1", "--no-http", discovery=True)
    try:
        topic = "homeassistant/device/ha1/config"
        peer.subscribe(topic)
        # Live or retained, depending on who came first; a subscriber that
        # comes after it was published must get it from the broker, retained.
        config = json.loads(peer.next(topic).payload)
        late = Peer(broker.port)
        try:
            late.subscribe(topic)
            message = late.next(topic)
        finally:
            late.close()
        assert message.retain
        assert json.loads(message.payload) == config
        check_schema(config, "ha1")
        # Every state topic it names is one the arm publishes.
        peer.subscribe("halfstep/ha1/#")
        peer.wait_value("halfstep/ha1/motor/5/counter", b"0")
        peer.subscribe("test/marker")
        peer.publish("test/marker", "x")
        peer.wait_value("test/marker", b"x")  # every retained message is in
        named = {c["state_topic"] for c in config["cmps"].values() if "state_topic" in c}
        assert named <= set(peer.retained)
        (button,) = (c for c in config["cmps"].values() if c["p"] == "button")
        assert serve.ask("C!W!0,L,H,100000,1") == ["OK"]  # 100 s
        peer.wait_value("halfstep/ha1/moving", b"true")
        peer.publish(button["command_topic"], button["payload_press"])
        peer.wait_value("halfstep/ha1/moving", b"false")
        first = serve.counters()[0]
        time.sleep(0.05)
        assert serve.counters()[0] == first  # stopped, not merely sampled so
    finally:
        assert serve.stop() == 0
