"""``--plot``: the numbers a plot is drawn from, and the files it writes.

The positions are checked against the engine's counters at the plot's own
sample instants, read back from ``PlotData`` (never from pixels); the files
are checked to be well-formed SVG (XML) and PNG (signature, chunks, CRCs).
"""

from __future__ import annotations

import struct
import sys
import xml.etree.ElementTree as ET
import zlib
from pathlib import Path

import pytest

from halfstep.cli.main import main
from halfstep.cli.plot import INSTALL_HINT, plot_data, readings_of
from halfstep.cli.simulate import ScriptLine, load_script
from halfstep.engine.session import Session
from halfstep.protocol.arm import DEFAULT_ARM, NS_PER_S
from halfstep.protocol.model import Motor
from halfstep.protocol.replies import OK, Counters

ROOT = Path(__file__).resolve().parents[2]
PICK = ROOT / "examples" / "pick-and-place.script"


def _engine_counters(commands: list[ScriptLine], t_ns: int) -> tuple[int, ...]:
    """The counters an engine reports at ``t_ns``, after the commands due by then."""
    session = Session(DEFAULT_ARM, robot=False)
    engine = session.engine
    for command in commands:
        if command.t_ns > t_ns:
            break
        session.answer(command.command, command.t_ns)
    engine.advance(max(t_ns, engine.now_ns))
    return engine.counters()


def test_positions_follow_the_rules_at_the_sample_instants() -> None:
    commands = [
        ScriptLine(1, 0, "C!W!0,L,H,200,1"),  # 1 ms per half-step, to -200 at 0.2 s
        ScriptLine(2, 100_000_000, "M!D!1,R,H,50,2"),  # 2 ms each, from 0.1 s to 0.2 s
    ]
    data = plot_data(commands, DEFAULT_ARM)
    assert data.end_ns == 200_000_000  # the chain is empty then
    assert data.moving == (Motor.BASE, Motor.SHOULDER)
    assert data.set_starts_ns == (0,)
    for t_ns, counters in zip(data.times_ns, data.counters, strict=True):
        base = -min(200, t_ns // 1_000_000)
        shoulder = 0 if t_ns < 100_000_000 else min(50, (t_ns - 100_000_000) // 2_000_000)
        assert counters == (base, shoulder, 0, 0, 0, 0), t_ns
    assert data.counters_at(150_000_000) == (-150, 25, 0, 0, 0, 0)
    # every instant something happened is a sample, so the corners are exact
    assert {0, 100_000_000, 200_000_000} <= set(data.times_ns)


def test_pick_and_place_samples_equal_the_engine() -> None:
    commands = load_script(str(PICK))
    data = plot_data(commands, DEFAULT_ARM)
    assert len(data.times_ns) > 2000
    assert list(data.times_ns) == sorted(set(data.times_ns))
    for index in range(0, len(data.times_ns), 37):
        t_ns = data.times_ns[index]
        assert data.counters[index] == _engine_counters(commands, t_ns), t_ns
    assert data.moving == (Motor.BASE, Motor.SHOULDER, Motor.ELBOW, Motor.PLIER)
    assert len(data.set_starts_ns) == 9  # one C and eight A sets
    assert [m.line for m in data.commands] == [c.number for c in commands]
    # the script's own I!! replies are what the plot's samples say there
    for mark in data.commands:
        if mark.command == "I!!":
            shown = " ".join(f"{m}:{n}" for m, n in enumerate(data.counters_at(mark.t_ns)))
            assert mark.reply == f"OK {shown}"


def test_a_counter_reset_and_an_error_are_shown() -> None:
    commands = [
        ScriptLine(1, 0, "C!W!0,R,H,100,1"),
        ScriptLine(2, 50_000_000, "C!!"),
        ScriptLine(3, 60_000_000, "C!W!0,L,T,1,1"),
    ]
    data = plot_data(commands, DEFAULT_ARM, until_ns=200_000_000)
    assert data.counters_at(49_999_999) == (49, 0, 0, 0, 0, 0)
    assert data.counters_at(50_000_000) == (0, 0, 0, 0, 0, 0)  # after the C!! of that instant
    assert data.counters_at(200_000_000) == (50, 0, 0, 0, 0, 0)
    assert [m.rejected for m in data.commands] == [False, False, True]
    assert data.end_ns == 200_000_000


def test_an_endless_move_ends_the_plot_a_second_on() -> None:
    data = plot_data([ScriptLine(1, 0, "C!W!2,R,U,0,1")], DEFAULT_ARM)
    assert data.end_ns == NS_PER_S
    assert data.counters[-1][Motor.ELBOW] == 1000


def test_readings_come_from_the_info_replies() -> None:
    commands = [ScriptLine(1, 0, "C!W!0,R,H,5,1"), ScriptLine(2, 10, "I!!")]
    replies = [OK, Counters((1, 2, 3, 4, 5, 6))]
    (reading,) = readings_of(commands, replies)
    assert (reading.t_ns, reading.counters) == (10, (1, 2, 3, 4, 5, 6))


def _check_png(raw: bytes) -> tuple[int, int]:
    assert raw[:8] == b"\x89PNG\r\n\x1a\n"
    offset, kinds = 8, []
    while offset < len(raw):
        (length,) = struct.unpack(">I", raw[offset : offset + 4])
        kind = raw[offset + 4 : offset + 8]
        body = raw[offset + 8 : offset + 8 + length]
        (crc,) = struct.unpack(">I", raw[offset + 8 + length : offset + 12 + length])
        assert zlib.crc32(kind + body) == crc, kind
        kinds.append(kind)
        offset += 12 + length
    assert kinds[0] == b"IHDR"
    assert kinds[-1] == b"IEND"
    assert b"IDAT" in kinds
    width, height = struct.unpack(">II", raw[16:24])
    return width, height


def test_simulate_writes_valid_svg_png_and_csv(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    expected = None
    for name in ("run.svg", "run.png", "run.csv"):
        assert main(["simulate", "--plot", str(tmp_path / name), str(PICK)]) == 0
        out, err = capsys.readouterr()
        assert err == ""
        expected = expected or out
        assert out == expected  # the replies are printed as without --plot
    root = ET.parse(tmp_path / "run.svg").getroot()
    assert root.tag == "{http://www.w3.org/2000/svg}svg"
    assert len(list(root.iter("{http://www.w3.org/2000/svg}path"))) > 50
    width, height = _check_png((tmp_path / "run.png").read_bytes())
    assert width > 500
    assert height > 500
    rows = (tmp_path / "run.csv").read_text().splitlines()
    assert rows[0] == "seconds,motor0,motor1,motor2,motor3,motor4,motor5"
    data = plot_data(load_script(str(PICK)), DEFAULT_ARM)
    assert len(rows) == len(data.times_ns) + 1
    seconds, *counters = rows[1001].split(",")
    assert round(float(seconds) * NS_PER_S) == data.times_ns[1000]
    assert tuple(int(c) for c in counters) == data.counters[1000]


def test_a_plot_of_nothing_moving_is_still_a_plot(tmp_path: Path) -> None:
    script = tmp_path / "idle.script"
    script.write_text("0 I!!\n")
    assert main(["simulate", "--plot", str(tmp_path / "idle.svg"), str(script)]) == 0
    assert ET.parse(tmp_path / "idle.svg").getroot().tag.endswith("svg")


def test_a_plot_suffix_must_name_a_format(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["simulate", "--plot", str(tmp_path / "run.jpg"), str(PICK)]) == 2
    out, err = capsys.readouterr()
    assert out == ""  # refused before anything ran
    assert "the suffix says the format: .svg, .png or .csv, got '.jpg'" in err


def test_without_matplotlib_a_message_says_how_to_install_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib fails
    assert main(["simulate", "--plot", str(tmp_path / "run.svg"), str(PICK)]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err == f"halfstep: {INSTALL_HINT}\n"
    assert "pip install 'halfstep[plot]'" in err
    assert not (tmp_path / "run.svg").exists()
    # a CSV needs no matplotlib
    assert main(["simulate", "--plot", str(tmp_path / "run.csv"), str(PICK)]) == 0


def test_an_unwritable_plot_is_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    target = tmp_path / "missing" / "run.svg"
    assert main(["simulate", "--plot", str(target), str(PICK)]) == 2
    assert f"--plot {target}: cannot write it: No such file or directory" in capsys.readouterr().err
