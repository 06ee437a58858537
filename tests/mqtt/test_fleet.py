"""``halfstep fleet`` against three ``serve`` processes on one mosquitto; the fleet page."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest

from rigs.serve_process import LoggedServe

from .broker import Broker, Peer
from .conftest import bridged, wait_online

ZEROS = "OK 0:0 1:0 2:0 3:0 4:0 5:0"
NAMES = ("arm-a", "arm-b", "arm-c")


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory, broker: Broker) -> Iterator[list[LoggedServe]]:
    folder = tmp_path_factory.mktemp("fleet")
    arms = [bridged(folder, broker, NAMES[0], "--http-port", "0")]
    arms += [bridged(folder, broker, name, "--no-http") for name in NAMES[1:]]
    try:
        wait_online(broker, *NAMES)
        yield arms
    finally:
        for arm in arms:
            assert arm.stop() == 0


def fleet_cli(broker: Broker, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "halfstep", "fleet", "--broker-port", str(broker.port), *args],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip


def test_fleet_lists_every_arm(fleet: list[LoggedServe], broker: Broker) -> None:
    result = fleet_cli(broker)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0].split() == ["ARM", "ROBOT", "ONLINE", "MOVING", "FAULT"]
    rows = [line.split() for line in lines[1:] if line.split()[0] in NAMES]
    assert rows == [[name, "sim", "online", "no", "-"] for name in NAMES]


def test_fleet_sends_a_line_to_all_and_prints_each_reply(
    fleet: list[LoggedServe], broker: Broker
) -> None:
    result = fleet_cli(broker, "send", "I!!")  # every online arm
    assert result.returncode == 0, result.stderr
    assert sorted(result.stdout.splitlines()) == [f"{name}: {ZEROS}" for name in NAMES]


def test_fleet_sends_to_one_arm(fleet: list[LoggedServe], broker: Broker) -> None:
    result = fleet_cli(broker, "send", "--arm", "arm-b", "C!W!3,L,H,5,1")
    assert (result.returncode, result.stdout) == (0, "arm-b: OK\n")
    result = fleet_cli(broker, "send", "--arm", "arm-b", "C!!")
    assert (result.returncode, result.stdout) == (0, "arm-b: OK\n")


def test_an_arm_that_is_not_there_times_out(fleet: list[LoggedServe], broker: Broker) -> None:
    result = fleet_cli(
        broker, "--timeout", "0.5", "send", "--arm", "ghost", "--arm", "arm-a", "I!!"
    )
    assert result.returncode == 1
    assert result.stdout.splitlines() == [f"arm-a: {ZEROS}", "ghost: no reply within 0.5 s"]


def test_the_panel_has_a_fleet_page(fleet: list[LoggedServe]) -> None:
    url = fleet[0].url
    with urllib.request.urlopen(url + "fleet.json", timeout=10) as answer:
        body = json.load(answer)
    assert body["enabled"] and body["instance"] == "arm-a" and body["connected"]
    arms = {arm["instance"]: arm for arm in body["arms"]}
    assert set(NAMES) <= set(arms)
    assert arms["arm-a"]["panel"] == url
    assert arms["arm-b"]["online"] and arms["arm-b"]["robot"] == "sim"
    assert arms["arm-b"]["panel"] is None  # --no-http
    with urllib.request.urlopen(url + "fleet", timeout=10) as answer:
        page = answer.read().decode()
    assert '<script src="/static/fleet.js"' in page
    # The panel links to it (fleet-link.js shows the link when /fleet.json says "enabled").
    with urllib.request.urlopen(url, timeout=10) as answer:
        panel = answer.read().decode()
    assert '<a id="fleet-link" href="/fleet" hidden>' in panel
    assert '<script src="/static/fleet-link.js"' in panel


def test_without_the_bridge_the_panel_has_no_fleet_page(tmp_path: Path) -> None:
    serve = LoggedServe(tmp_path / "serve.log", "--http-port", "0")
    try:
        with pytest.raises(urllib.error.HTTPError) as raised:
            urllib.request.urlopen(serve.url + "fleet", timeout=10)
        raised.value.close()
        assert raised.value.code == 404
        with urllib.request.urlopen(serve.url + "fleet.json", timeout=10) as answer:
            assert json.load(answer) == {
                "enabled": False, "instance": None, "connected": False, "arms": [],
            }  # fmt: skip
    finally:
        assert serve.stop() == 0


def test_forget_clears_an_arms_retained_topics(tmp_path: Path, broker: Broker) -> None:
    serve = bridged(tmp_path, broker, "gone", "--no-http", discovery=True)
    peer = Peer(broker.port)
    try:
        peer.subscribe("halfstep/gone/availability")
        peer.wait_value("halfstep/gone/availability", b"online")
        assert serve.stop() == 0
        result = fleet_cli(broker, "forget", "gone")
        assert result.returncode == 0, result.stderr
        assert "retained topics cleared" in result.stdout
        later = Peer(broker.port)
        try:
            later.subscribe("halfstep/gone/#")
            later.subscribe("homeassistant/device/gone/config")
            later.subscribe("test/marker")
            later.publish("test/marker", "x")
            later.wait_value("test/marker", b"x")  # after every retained message
            assert later.retained == {"test/marker": b"x"}
        finally:
            later.close()
    finally:
        peer.close()


def test_ctrl_c_after_a_move_sends_stop_all_to_the_same_arms(
    fleet: list[LoggedServe], broker: Broker
) -> None:
    arm_c = fleet[2]
    command = [sys.executable, "-m", "halfstep", "fleet", "--broker-port", str(broker.port),
               "--timeout", "3", "send", "--arm", "arm-c", "--arm", "ghost",
               "C!W!4,L,H,100000,1"]  # fmt: skip
    fleet_process = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        assert fleet_process.stdout is not None
        assert fleet_process.stdout.readline() == "arm-c: OK\n"  # 100 s of motor 4
        first = arm_c.counters()[4]
        fleet_process.send_signal(signal.SIGINT)  # ghost's reply still awaited
        _, err = fleet_process.communicate(timeout=30)
    finally:
        fleet_process.kill()
    assert fleet_process.returncode == 130
    assert "interrupted; stop-all C!W!A,N,H,0,1 sent; not confirmed by ghost (no reply)" in err
    stopped = arm_c.counters()[4]
    assert stopped != first  # it did move meanwhile
    time.sleep(0.05)
    assert arm_c.counters()[4] == stopped  # and is still now
    assert arm_c.ask("C!W!4,I,U,0,1") == ["OK"]  # back to 0 for the other tests
    deadline = time.monotonic() + 15
    while arm_c.counters()[4] != 0:
        assert time.monotonic() < deadline
        time.sleep(0.05)


def test_send_help_says_the_timeout_is_each_arms_and_what_ctrl_c_does() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "halfstep", "fleet", "send", "--help"],
        capture_output=True, text=True, timeout=60, check=True,
    )  # fmt: skip
    text = " ".join(result.stdout.split())
    assert "Each arm has --timeout seconds" in text
    assert "Ctrl-C after a line that may move a motor sends stop-all" in text
