"""``robot = "gpio"`` against the real libgpiod (the gpiod wheel), on the shim's fake chip.

The shim (gpiochip_shim.c, LD_PRELOAD) fakes /dev/gpiochip0 for the server
and its step process and logs every line change; the counts ``I!!`` reports
must be the STEP pulses on the lines, the directions the DIR lines'.
"""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

import pytest

from rigs.serve_process import Serve, connect, counts

from .shim import build, read_log, steps

pytest.importorskip("gpiod")

STARTUP = re.compile(r"serving on (?P<host>[0-9.]+):(?P<port>\d+)\b.*\(robot: gpio;")
# motor n: STEP on line 2n+2, DIR on 2n+3 (motors 0-3); 4 and 5 on ULN2003 boards.
STEPDIR = {n: (2 * n + 2, 2 * n + 3) for n in range(4)}
ULN = {4: (20, 21, 22, 23), 5: (24, 25, 26, 27)}


def _config(path: Path) -> Path:
    lines = ['robot = "gpio"', "[gpio]", 'chip = "/dev/gpiochip0"', "release_when_idle = false"]
    for motor, (step, direction) in STEPDIR.items():
        lines += [
            f"[motor.{motor}.driver]",
            'kind = "stepdir"',
            f"step = {step}",
            f'dir = "GPIO{direction}"',  # a line name, looked up by libgpiod
        ]
    for motor, pins in ULN.items():
        lines += [f"[motor.{motor}.driver]", 'kind = "uln2003"', f"pins = {list(pins)}"]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_gpio_robot_drives_libgpiod_and_the_lines_show_every_step(tmp_path: Path) -> None:
    shim = build(tmp_path)
    log = tmp_path / "lines.log"
    config = _config(tmp_path / "arm.toml")
    env = {"LD_PRELOAD": str(shim), "HALFSTEP_SHIM_LOG": str(log)}
    old = {key: os.environ.get(key) for key in env}
    os.environ.update(env)
    try:
        process = Serve("--port", "0", "--no-http", "--config", str(config))
    finally:
        for key, value in old.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
    try:
        match = process.wait_log(STARTUP, timeout_s=60)
        client = connect((match["host"], int(match["port"])))
        try:
            assert client.ask("C!W!0,R,H,40,1|1,L,H,30,1|2,R,H,25,2|3,L,H,5,1|4,R,H,16,1") == ["OK"]
            deadline = time.monotonic() + 30
            while True:
                made = counts(client.ask("I!!")[0])
                if made == [40, -30, 25, -5, 16, 0] or time.monotonic() > deadline:
                    break
                time.sleep(0.05)
            assert made == [40, -30, 25, -5, 16, 0]
            # I!! counts at its arrival plus the lead: the last steps are a
            # lead away on the lines. Let them be made before stopping.
            time.sleep(0.2)
        finally:
            client.close()
        assert process.stop() == 0
    finally:
        process.close()
    changes = read_log(log)
    expected = {0: (40, 1), 1: (30, 0), 2: (25, 1), 3: (5, 0)}
    for motor, (count, direction) in expected.items():
        made = steps(changes, *STEPDIR[motor])
        assert len(made) == count, motor
        assert {d for _, d in made} == {direction}, motor
    coil_writes = [c for c in changes if c.line in ULN[4]]
    assert len(coil_writes) >= 16  # the half-step sequence on the coils
    assert not [c for c in changes if c.line in ULN[5] and c.value]  # motor 5 never moved
