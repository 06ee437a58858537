"""``halfstep simulate`` (decisions.md, section 7): golden scripts and script errors.

Each ``tests/golden/NAME.script`` runs with ``NAME.toml`` as its configuration
if there is one, and its whole output must be ``NAME.expected``; with
``NAME.trace.expected`` it runs once more with ``--trace``. The expected files
were written from the rules, then compared with the program.
"""

from __future__ import annotations

import io
import os
import subprocess
import sys
from pathlib import Path

import pytest

from halfstep.cli.main import main

GOLDEN = Path(__file__).resolve().parent.parent / "golden"
SCRIPTS = sorted(GOLDEN.glob("*.script"))
TRACED = [p for p in SCRIPTS if p.with_suffix(".trace.expected").exists()]
ROOT = Path(__file__).resolve().parents[2]


def _run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    status = main(list(args))
    out, err = capsys.readouterr()
    return status, out, err


def _stdin(data: bytes) -> io.TextIOWrapper:
    return io.TextIOWrapper(io.BytesIO(data), encoding="utf-8")


def _args(script: Path) -> list[str]:
    args = ["simulate"]
    config = script.with_suffix(".toml")
    if config.exists():
        args += ["--config", str(config)]
    return [*args, str(script)]


# -- golden files ----------------------------------------------------------------


def test_the_golden_files_are_complete() -> None:
    assert len(SCRIPTS) >= 15
    assert len(TRACED) >= 5
    assert any(p.with_suffix(".toml").exists() for p in TRACED)
    for script in SCRIPTS:
        assert script.with_suffix(".expected").exists(), script.name
    names = {p.name for p in GOLDEN.iterdir()}
    for name in names:
        stem = name.split(".", 1)[0]
        assert f"{stem}.script" in names, f"{name} has no script"


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.stem)
def test_golden(script: Path, capsys: pytest.CaptureFixture[str]) -> None:
    status, out, err = _run(capsys, *_args(script))
    assert (status, err) == (0, "")
    assert out == script.with_suffix(".expected").read_text(encoding="utf-8")


@pytest.mark.parametrize("script", TRACED, ids=lambda p: p.stem)
def test_golden_trace(script: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = _args(script)
    status, out, err = _run(capsys, args[0], "--trace", *args[1:])
    assert (status, err) == (0, "")
    assert out == script.with_suffix(".trace.expected").read_text(encoding="utf-8")
    # Without the comment lines, a trace is the plain output.
    replies = "".join(line for line in out.splitlines(keepends=True) if " # " not in line)
    assert replies == script.with_suffix(".expected").read_text(encoding="utf-8")


# -- input -------------------------------------------------------------------------


def test_the_script_comes_from_stdin_by_default(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(sys, "stdin", _stdin(b"0 C!W!0,L,H,200,1\n0.1 I!!\n0.2005 I!!\n"))
    status, out, err = _run(capsys, "simulate")
    assert (status, err) == (0, "")
    assert out == (GOLDEN / "decisions_timing.expected").read_text(encoding="utf-8")


def test_crlf_line_ends_are_fine(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    script = tmp_path / "crlf.script"
    script.write_bytes(b"0 C!W!0,R,H,3,1\r\n\r\n0.002 I!!\r\n")
    status, out, err = _run(capsys, "simulate", str(script))
    assert (status, err) == (0, "")
    assert out == "0.000000 OK\n0.002000 OK 0:2 1:0 2:0 3:0 4:0 5:0\n"


def test_an_empty_script_prints_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    script = tmp_path / "empty.script"
    script.write_text("# only a comment\n\n", encoding="utf-8")
    assert _run(capsys, "simulate", str(script)) == (0, "", "")


@pytest.mark.parametrize(
    ("data", "reply"),
    [
        (b"0 C!W!0,L,H,1,1\xff", "ERR column 14: byte 0xFF is not allowed"),
        (b"0 C!W!0,L,H,1,\xc3\xa9", "ERR column 13: byte 0xC3 is not allowed"),  # UTF-8 e-acute
        # A no-break space (UTF-8) or an em space is no blank: it is part of the command.
        (b"0 C!W!0,L,H,1,1\xc2\xa0", "ERR column 14: byte 0xC2 is not allowed"),
        (b"0 I!!\xe2\x80\x83", "ERR column 4: byte 0xE2 is not allowed"),
        (b"0 C!W!0,L,H,1,1\x00", "ERR column 14: byte 0x00 is not allowed"),
        (b"0 I!!\rI!!", "ERR column 4: byte 0x0D is not allowed"),  # a CR inside a line
    ],
)
def test_a_byte_outside_printable_ascii_is_reported_as_on_the_wire(
    data: bytes, reply: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    script = tmp_path / "bytes.script"
    script.write_bytes(data + b"\n0 I!!\n")
    status, out, err = _run(capsys, "simulate", str(script))
    assert (status, err) == (0, "")
    assert out == (
        f"0.000000 {reply}: commands are printable ASCII only\n"
        "0.000000 OK 0:0 1:0 2:0 3:0 4:0 5:0\n"
    )
    # halfstep check says the same of the command.
    check = tmp_path / "bytes.txt"
    check.write_bytes(data.split(b" ", 1)[1] + b"\n")
    status, out, _ = _run(capsys, "check", str(check))
    assert (status, out) == (1, f"1: {reply}: commands are printable ASCII only\n")


def test_blanks_around_the_fields_may_be_spaces_or_tabs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    script = tmp_path / "blanks.script"
    script.write_bytes(b"\t0\t \tC!W!0,R,H,3,1 \t\r\n\f\n 0.002\vI!!\v\n")
    status, out, err = _run(capsys, "simulate", str(script))
    assert (status, err) == (0, "")
    assert out == "0.000000 OK\n0.002000 OK 0:2 1:0 2:0 3:0 4:0 5:0\n"


# -- --until and --trace -------------------------------------------------------------


def test_until_lets_time_run_on_after_the_last_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    script = tmp_path / "until.script"
    script.write_text("0 C!W!0,R,H,2,1\n", encoding="utf-8")
    status, out, _ = _run(capsys, "simulate", "--trace", str(script))
    assert status == 0
    assert "ended" not in out  # nothing runs past the last line by itself
    status, out, err = _run(capsys, "simulate", "--trace", "--until", "1", str(script))
    assert (status, err) == (0, "")
    assert out.splitlines()[-3:] == [
        "0.000000 OK",
        "0.002000 #   motor 0 (base) ended: 2 half-steps made, counter 2",
        "0.002000 # set 1 over: all instructions ended",
    ]
    status, out, err = _run(capsys, "simulate", "--until", "1", str(script))
    assert (status, out, err) == (0, "0.000000 OK\n", "")


@pytest.mark.parametrize("until", ["soon", "-1", "1e3", ""])
def test_a_bad_until_is_a_usage_error(
    until: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    script = tmp_path / "s.script"
    script.write_text("0 I!!\n", encoding="utf-8")
    status, out, err = _run(capsys, "simulate", f"--until={until}", str(script))
    assert (status, out) == (2, "")
    assert err == f"halfstep: --until must be plain decimal seconds, got {until!r}\n"


# -- script errors ---------------------------------------------------------------------


def _script_error(tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str) -> tuple[str, str]:
    script = tmp_path / "bad.script"
    script.write_text(text, encoding="utf-8")
    status, out, err = _run(capsys, "simulate", str(script))
    assert (status, out) == (2, "")  # no reply printed: nothing was run
    return str(script), err


@pytest.mark.parametrize("time", ["abc", "-1", "1e3", "0,5", "1.2.3", "inf", "+1", "1s", "."])
def test_a_bad_time_names_its_line(
    time: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    name, err = _script_error(tmp_path, capsys, f"0 C!W!0,R,U,0,1\n\n{time} I!!\n")
    assert err == (
        f"halfstep: {name}:3: time must be plain decimal seconds (like 0.25), got {time!r}\n"
    )


def test_a_decreasing_time_names_its_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    name, err = _script_error(tmp_path, capsys, "0 I!!\n0.5 I!!\n# fine so far\n0.4 I!!\n")
    assert err == (
        f"halfstep: {name}:4: time 0.4 is earlier than the line before (0.500000); "
        "times must not decrease\n"
    )


def test_a_missing_command_names_its_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    name, err = _script_error(tmp_path, capsys, "0 I!!\n0.5   # nothing to do\n")
    assert err == f"halfstep: {name}:2: expected '<seconds> <command>', got '0.5'\n"


def test_a_bad_line_late_in_the_script_stops_it_before_any_reply(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    lines = "".join(f"{k} I!!\n" for k in range(6)) + "later I!!\n"
    name, err = _script_error(tmp_path, capsys, lines)
    assert err.startswith(f"halfstep: {name}:7: ")


def test_a_bad_line_on_stdin_is_named_after_stdin(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(sys, "stdin", _stdin(b"0 I!!\nnow I!!\n"))
    status, out, err = _run(capsys, "simulate")
    assert (status, out) == (2, "")
    assert err == "halfstep: <stdin>:2: time must be plain decimal seconds (like 0.25), got 'now'\n"


def test_an_unreadable_script(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "missing.script"
    status, out, err = _run(capsys, "simulate", str(missing))
    assert (status, out) == (2, "")
    assert err == f"halfstep: {missing}: cannot read it: No such file or directory\n"
    status, out, err = _run(capsys, "simulate", str(tmp_path))
    assert (status, out) == (2, "")
    assert err.startswith(f"halfstep: {tmp_path}: cannot read it: ")


def test_a_bad_configuration_runs_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "arm.toml"
    config.write_text("[motor.0]\nspeed = 2\n", encoding="utf-8")
    script = tmp_path / "s.script"
    script.write_text("0 I!!\n", encoding="utf-8")
    status, out, err = _run(capsys, "simulate", "--config", str(config), str(script))
    assert (status, out) == (2, "")
    assert err.startswith(f"halfstep: {config}: motor.0.speed: unknown key")
    assert err.count("\n") == 1


# -- the real command ---------------------------------------------------------------


def _environment() -> dict[str, str]:
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    return env


def test_the_console_script_runs_a_golden_file() -> None:
    command = ROOT / ".venv" / "bin" / "halfstep"
    if not command.exists():
        pytest.skip("no console script: the project is not installed in .venv")
    script = GOLDEN / "nowait_sets.script"
    done = subprocess.run(
        [str(command), "simulate", "--trace", str(script)],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
        env=_environment(),
    )
    assert (done.returncode, done.stderr) == (0, "")
    assert done.stdout == (GOLDEN / "nowait_sets.trace.expected").read_text(encoding="utf-8")


def test_python_dash_m_reads_stdin_and_reports_script_errors() -> None:
    def run(text: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "halfstep", "simulate"],
            input=text,
            capture_output=True,
            text=True,
            timeout=30,
            check=False,
            env=_environment(),
        )

    done = run((GOLDEN / "original_4_two_motors.script").read_text(encoding="utf-8"))
    assert (done.returncode, done.stderr) == (0, "")
    assert done.stdout == (GOLDEN / "original_4_two_motors.expected").read_text(encoding="utf-8")
    done = run("0 I!!\n0.5\n")
    assert (done.returncode, done.stdout) == (2, "")
    assert done.stderr == "halfstep: <stdin>:2: expected '<seconds> <command>', got '0.5'\n"
