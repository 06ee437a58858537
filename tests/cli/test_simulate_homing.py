"""``simulate`` with the simulated robot's switches (``[motor.N] endstop``):
``HOME`` homes in virtual time, exactly, and a stop later in the script
cancels it (docs/simulate.md; docs/protocol.md 1.4.4)."""

from __future__ import annotations

import subprocess
import sys
from decimal import Decimal
from pathlib import Path

from halfstep.cli.simulate import read_script, run_script
from halfstep.config import parse_config
from halfstep.config.sim import SimSettings

DONE_WHEN = {"motor": {"1": {"endstop": -1200, "home": "L", "max": 500}}}


def simulate(data: dict[str, object], text: str) -> list[str]:
    config = parse_config(data)
    settings = config.robot_settings["sim"]
    assert isinstance(settings, SimSettings)
    out: list[str] = []
    script = read_script(text.splitlines(), "test")
    run_script(script, config.arm, out.append, switches=settings.switches)
    return [line.rstrip("\n").split(" 2.position")[0] for line in out]


def test_the_issue_scenario_in_virtual_time() -> None:
    lines = simulate(
        DONE_WHEN,
        "0 HOME 1\n0.5 I!!\n4 STATUS\n4 HOME HERE 1\n4 C!W!1,R,H,600,1\n4 C!W!1,R,U,0,1\n5 I!!\n",
    )
    assert lines == [
        "0.500000 OK 0:0 1:-250 2:0 3:0 4:0 5:0",  # seeking, 2 ms a half-step
        # seek 1200 at 2 ms (2.4 s), back off 100 at 2 ms, touch 100 at 4 ms
        "3.000000 OK",
        "4.000000 OK chain=0 fault=false reinit=false 0.position=0 0.counter=0 "
        "0.homed=false 0.uncertain=false 0.moving=false 0.bound=0 1.position=0 "
        "1.counter=-1200 1.homed=true 1.uncertain=false 1.moving=false 1.bound=0",
        "4.000000 OK",
        "4.000000 ERR soft limit: motor 1 would reach 600, its max is 500",
        "4.000000 OK",
        "5.000000 OK 0:0 1:-700 2:0 3:0 4:0 5:0",  # 500 further, at the limit
    ]


def test_a_stop_later_in_the_script_cancels_the_home() -> None:
    lines = simulate(DONE_WHEN, "0 HOME\n1 C!W!0,R,H,5,1\n1.5 C!W!A,N,H,0,1\n2 I!!\n")
    assert lines == [
        "1.000000 ERR homing in progress; a stop (C!W!A,N,H,0,1) cancels it",
        "1.500000 ERR motor 1: homing cancelled by a stop",
        "1.500000 OK",
        "2.000000 OK 0:0 1:-750 2:0 3:0 4:0 5:0",
    ]


def test_an_endless_seek_is_given_up() -> None:
    data = {"motor": {"1": {"endstop": -(10**9), "home": "L", "interval": Decimal("0.01")}}}
    assert simulate(data, "0 HOME\n") == ["120.000000 # HOME still under way: given up"]


def test_the_command_line(tmp_path: Path) -> None:
    config = tmp_path / "arm.toml"
    config.write_text('[motor.2]\nendstop = 30\nhome = "R"\nhome_backoff = 5\n', encoding="utf-8")
    script = tmp_path / "home.script"
    script.write_text("0 HOME 2\n1 I!!\n", encoding="utf-8")
    done = subprocess.run(
        [sys.executable, "-m", "halfstep", "simulate", "--config", str(config), str(script)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    # seek 30 at 2 ms, back off 5 at 2 ms, touch 5 at 4 ms: 0.09 s
    assert done.stdout.splitlines() == ["0.090000 OK", "1.000000 OK 0:0 1:0 2:30 3:0 4:0 5:0"]


def test_a_ramped_motor_homes_on_its_simulated_switch() -> None:
    # With accel the seek, back-off and touch ramp (decisions.md 8); the
    # switch stops the motor dead, and it is homed exactly there.
    ramped = {"motor": {"1": {**DONE_WHEN["motor"]["1"], "accel": 2000}}}
    lines = simulate(ramped, "0 HOME 1\n6 I!!\n6 STATUS\n")
    done, counters, status = lines
    assert done.endswith(" OK") and 3 < float(done.split()[0]) < 4  # slower than 3 s without
    assert counters == "6.000000 OK 0:0 1:-1200 2:0 3:0 4:0 5:0"
    assert "1.position=0 1.counter=-1200 1.homed=true" in status


def test_a_stop_during_a_ramped_seek_still_stops_at_the_switch() -> None:
    # At 2.48 s the seek (500 half-steps a second) is 23 from the switch and
    # needs 63 to rest: the slow-down is watched, the switch stops it there.
    ramped = {"motor": {"1": {"endstop": -1200, "home": "L", "accel": 2000}}}
    lines = simulate(ramped, "0 HOME 1\n2.48 C!W!A,N,U,0,1\n2.48 I!!\n4 I!!\n")
    assert lines == [
        "2.480000 ERR motor 1: homing cancelled by a stop",
        "2.480000 OK",
        "2.480000 OK 0:0 1:-1177 2:0 3:0 4:0 5:0",
        "4.000000 OK 0:0 1:-1200 2:0 3:0 4:0 5:0",  # not -1240
    ]
