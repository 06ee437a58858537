"""``--plot`` of ramped runs: position sampled along the curve, speed from the phases.

The runs are built by hand (``ramp.move`` + ``plan.Run``) and given to the
plot's pure parts (``ramp_spans``, ``RampSpan``, ``speeds_of``) and to its
writer, as the engine makes them for a motor with ``accel``; the last test
runs the engine itself, and one ``play --dry-run --plot``. A script without
ramps plots as before.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import replace
from fractions import Fraction
from pathlib import Path

from halfstep.cli.main import main
from halfstep.cli.plot import (
    RAMP_SAMPLES,
    PlotData,
    RampSpan,
    plot_data,
    ramp_spans,
    speeds_of,
    write_plot,
)
from halfstep.cli.simulate import ScriptLine
from halfstep.engine import ramp
from halfstep.engine.events import InstructionStarted, InstructionStopped, StopReason
from halfstep.engine.plan import Run
from halfstep.protocol.arm import DEFAULT_ARM
from halfstep.protocol.model import Motor

from .conftest import instruction

MS = 1_000_000
S = 1_000_000_000
A2000 = ramp.accel_per_ns2(2000)


def ramped_run(run_id: int, direction: int, count: int, start: int = 0) -> Run:
    (motion,) = ramp.move(ramp.at_rest(start), direction, count, 1 * MS, A2000)
    return Run(run_id, Motor.BASE, direction, motion.time_of_step(1), 1 * MS, count, motion)


def test_the_speed_is_read_from_the_phases_of_issue_21s_example() -> None:
    run = ramped_run(1, -1, 2000)  # 0.5 s up to 1000/s, cruise to 2 s, down to rest at 2.5 s
    (span,) = ramp_spans(
        [InstructionStarted(0, 1, Motor.BASE, instruction("0,L,H,2000,1"), run, 2500 * MS)]
    )
    assert span == RampSpan(run, None) and span.until_ns == 2500 * MS
    times = [0, 250 * MS, 500 * MS, 1500 * MS, 2250 * MS, 2500 * MS, 3 * S]
    speeds = speeds_of([span], times)
    assert speeds[Motor.BASE] == (0.0, -500.0, -1000.0, -1000.0, -500.0, 0.0, 0.0)
    assert all(speeds[m] == () for m in Motor if m is not Motor.BASE)
    assert span.speed_at(100 * MS) == Fraction(-200)  # A t, exactly


def test_the_samples_follow_each_ramp_and_its_boundaries() -> None:
    span = RampSpan(ramped_run(1, 1, 2000))
    instants = span.instants(10 * S)
    boundaries = {0, 500 * MS, 2000 * MS, 2500 * MS}
    inside_up = {500 * MS * i // RAMP_SAMPLES for i in range(1, RAMP_SAMPLES)}
    inside_down = {2000 * MS + 500 * MS * i // RAMP_SAMPLES for i in range(1, RAMP_SAMPLES)}
    assert instants == boundaries | inside_up | inside_down
    assert span.instants(1 * S) == {0, 500 * MS} | inside_up  # never past the plot's end


def test_a_stopped_run_gives_way_to_the_slow_down_after_it() -> None:
    run = ramped_run(1, 1, 2000)
    assert run.motion is not None
    kept, state = run.motion.cut(1 * S)
    stop_motion = ramp.slow_to_rest(state, A2000)  # STOP ALL at 1 s: at rest on 1000 at 1.5 s
    stop = Run(2, Motor.BASE, 1, stop_motion.time_of_step(1), 1 * MS, 250, stop_motion)
    events = [
        InstructionStarted(0, 1, Motor.BASE, instruction("0,R,H,2000,1"), run, 2500 * MS),
        InstructionStopped(
            1 * S,
            1,
            Motor.BASE,
            instruction("0,R,H,2000,1"),
            run.truncated(1 * S),
            kept,
            kept,
            StopReason.CANCELLED,
        ),
        InstructionStarted(1 * S, 2, Motor.BASE, instruction("0,R,H,250,1"), stop, 1500 * MS),
    ]
    spans = ramp_spans(events)
    assert spans == (RampSpan(run, 1 * S), RampSpan(stop, None))
    speeds = speeds_of(spans, [999 * MS, 1 * S, 1250 * MS, 1500 * MS])
    assert speeds[Motor.BASE] == (1000.0, 1000.0, 500.0, 0.0)
    assert spans[0].speed_at(1 * S) == 0  # the cut run itself no longer moves the motor


def test_a_ramped_plot_writes_its_speeds_in_the_csv_and_a_speed_panel(tmp_path: Path) -> None:
    times = (0, 250 * MS, 500 * MS)
    data = PlotData(
        arm=DEFAULT_ARM,
        times_ns=times,
        counters=((0,) * 6, (62,) + (0,) * 5, (250,) + (0,) * 5),
        set_starts_ns=(0,),
        commands=(),
        end_ns=500 * MS,
        speeds=((0.0, 500.0, 1000.0), (), (), (), (), ()),
    )
    assert data.ramped == (Motor.BASE,)
    write_plot(data, str(tmp_path / "ramp.csv"))
    assert (tmp_path / "ramp.csv").read_text(encoding="ascii").splitlines() == [
        "seconds,motor0,motor1,motor2,motor3,motor4,motor5,motor0_speed",
        "0.000000000,0,0,0,0,0,0,0.000000",
        "0.250000000,62,0,0,0,0,0,500.000000",
        "0.500000000,250,0,0,0,0,0,1000.000000",
    ]
    write_plot(data, str(tmp_path / "ramp.svg"))

    def panels(path: Path) -> int:
        root = ET.parse(path).getroot()
        return sum(
            1
            for g in root.iter("{http://www.w3.org/2000/svg}g")
            if g.get("id", "").startswith("axes_")
        )

    write_plot(replace(data, speeds=()), str(tmp_path / "plain.svg"))
    # the position (and its degrees), and the speed under it
    assert panels(tmp_path / "ramp.svg") == panels(tmp_path / "plain.svg") + 1


def test_a_script_without_ramps_has_no_speeds_and_the_same_csv(tmp_path: Path) -> None:
    data = plot_data([ScriptLine(1, 0, "C!W!0,R,H,10,1")], DEFAULT_ARM)
    assert data.speeds == () and data.ramped == ()
    write_plot(data, str(tmp_path / "plain.csv"))
    header = (tmp_path / "plain.csv").read_text(encoding="ascii").splitlines()[0]
    assert header == "seconds,motor0,motor1,motor2,motor3,motor4,motor5"


def test_the_engines_ramps_are_plotted_a_stop_all_slowing_the_base_to_rest() -> None:
    # Through the engine: the base ramps (accel 2000), STOP ALL at 1 s slows it
    # from 1,000 half-steps/s to rest on 1,000 at 1.5 s (issue 21's Done-when).
    base = replace(DEFAULT_ARM[Motor.BASE], accel=Fraction(2000))
    arm = replace(DEFAULT_ARM, motors=(base, *DEFAULT_ARM.motors[1:]))
    commands = [ScriptLine(1, 0, "C!W!0,R,H,2000,1"), ScriptLine(2, S, "C!W!A,N,H,0,1")]
    data = plot_data(commands, arm, until_ns=2 * S)
    assert data.ramped == (Motor.BASE,)
    speed = dict(zip(data.times_ns, data.speeds[Motor.BASE], strict=True))
    count = dict(zip(data.times_ns, data.positions(Motor.BASE), strict=True))
    assert (speed[S // 2], count[S // 2]) == (1000.0, 250)
    assert (speed[S], count[S]) == (1000.0, 750)
    assert (speed[3 * S // 2], count[3 * S // 2]) == (0.0, 1000)
    # Slowing uniformly at A between them, sampled inside the slow-down.
    inside = [t for t in data.times_ns if S < t < 3 * S // 2]
    assert len(inside) >= RAMP_SAMPLES - 1
    for t in inside:
        assert abs(speed[t] - (1000 - 2000 * (t - S) / S)) < 1e-6


def test_play_dry_run_plots_the_ramps_of_its_configuration(tmp_path: Path) -> None:
    """``play --plot`` draws the ramps too: the dry run, through ``main``."""
    config = tmp_path / "arm.toml"
    config.write_text("[motor.0]\naccel = 2000\n", encoding="ascii")
    script = tmp_path / "move.script"
    script.write_text("0 C!W!0,R,H,2000,1\n", encoding="ascii")
    out = tmp_path / "play.csv"
    argv = ["play", "--dry-run", "--config", str(config), "--plot", str(out), str(script)]
    assert main(argv) == 0
    lines = out.read_text(encoding="ascii").splitlines()
    assert lines[0] == "seconds,motor0,motor1,motor2,motor3,motor4,motor5,motor0_speed"
    rows = [line.split(",") for line in lines[1:]]
    at = {row[0]: (int(row[1]), float(row[7])) for row in rows}
    # decisions.md 8's example: 250 half-steps and full rate at 0.5 s, at rest on 2,000 at 2.5 s
    assert at["0.500000000"] == (250, 1000.0)
    assert at["2.500000000"] == (2000, 0.0)
