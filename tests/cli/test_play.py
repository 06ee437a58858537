"""``halfstep play`` against a real ``halfstep serve`` on the simulated robot.

The server is a subprocess (real step clock, real sockets), so timings are
loose: counters read while a motor moves are compared with ``simulate``'s
within ``TOLERANCE`` half-steps (1 ms each at full speed, far more than the
few ms the docs state), counters read once every motor is still, exactly.
"""

from __future__ import annotations

import os
import pty
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from halfstep.cli.main import main
from rigs.serve_process import COUNTERS, LoggedServe

from .conftest import chain_is_empty, still

# Half-steps a live counter may differ from simulate's: generous, since the
# machine is shared; docs/teach.md gives what is measured.
TOLERANCE = 60

SCRIPT = """\
# base and shoulder at once; then the elbow, queued; then the wrist, merged
0     C!W!0,R,H,300,1|1,L,D,20,2
0.1   I!!
0.2   A!W!2,R,H,100,1
0.5   I!!
0.6   M!D!3,L,S,0.2,1
0.7   I!!
0.7   C!W!0,L,T,1,1
1.0   I!!
"""


def _write(tmp_path: Path, text: str, name: str = "run.script") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _simulated(script: Path, capsys: pytest.CaptureFixture[str]) -> list[str]:
    assert main(["simulate", str(script)]) == 0
    return capsys.readouterr().out.splitlines()


def _play(serve: LoggedServe, *args: str, timeout: float = 30) -> subprocess.CompletedProcess[str]:
    command = [sys.executable, "-m", "halfstep", "play", "--port", str(serve.port), *args]
    return subprocess.run(command, capture_output=True, text=True, timeout=timeout, check=False)


def _start_play(serve: LoggedServe, script: Path) -> subprocess.Popen[str]:
    command = [sys.executable, "-m", "halfstep", "play", "--port", str(serve.port), str(script)]
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _assert_close(live: list[str], simulated: list[str], exact: set[int]) -> None:
    assert len(live) == len(simulated)
    for index, (got, want) in enumerate(zip(live, simulated, strict=True)):
        got_time, got_reply = got.split(" ", 1)
        want_time, want_reply = want.split(" ", 1)
        assert got_time == want_time
        got_counters, want_counters = COUNTERS.fullmatch(got_reply), COUNTERS.fullmatch(want_reply)
        if want_counters is None:
            assert got_reply == want_reply
            continue
        assert got_counters is not None, got
        pairs = zip(got_counters.groups(), want_counters.groups(), strict=True)
        differences = [abs(int(a) - int(b)) for a, b in pairs]
        if index in exact:
            assert got == want
        assert max(differences) <= TOLERANCE, (got, want)


def test_replies_equal_simulate_line_by_line(
    fresh: LoggedServe, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    script = _write(tmp_path, SCRIPT)
    simulated = _simulated(script, capsys)
    done = _play(fresh, "--keep-going", str(script))
    assert done.returncode == 1, done.stderr  # the ERR line, gone past
    assert done.stderr == ""  # no progress bar when piped
    # the last I!! comes when every motor is still: exactly simulate's counters
    _assert_close(done.stdout.splitlines(), simulated, exact={len(simulated) - 1})
    assert simulated[-1] == "1.000000 OK 0:300 1:-228 2:100 3:-200 4:0 5:0"


def test_dry_run_prints_what_simulate_prints(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    script = _write(tmp_path, SCRIPT)
    simulated = _simulated(script, capsys)
    assert main(["play", "--dry-run", "--keep-going", str(script)]) == 1
    assert capsys.readouterr().out.splitlines() == simulated
    # without --keep-going the ERR line (the 7th) is the last one
    assert main(["play", "--dry-run", str(script)]) == 1
    out, err = capsys.readouterr()
    assert out.splitlines() == simulated[:7]
    assert f"{script}:8: answered ERR; play stopped" in err


def test_an_err_line_stops_the_play_and_the_motors(fresh: LoggedServe, tmp_path: Path) -> None:
    script = _write(tmp_path, "0 C!W!0,R,H,5000,1\n0.1 C!W!0,L,T,1,1\n0.3 I!!\n")
    started = time.monotonic()
    done = _play(fresh, str(script))
    assert time.monotonic() - started < 5  # not waiting for line 3, nor for the move
    assert done.returncode == 1
    assert (
        done.stdout
        == "0.000000 OK\n0.100000 ERR column 9: unit must be one of H, D, S, U, got 'T'\n"
    )
    assert f"{script}:2: answered ERR; play stopped and every motor with it" in done.stderr
    first = still(fresh)
    # It moved (about 50 half-steps by 0.1 s, fewer by the lead and a loaded machine's delays)
    # and stopped at the ERR, far from its 5000.
    assert 0 < first[0] <= 1000
    assert chain_is_empty(fresh)


def test_ctrl_c_stops_every_motor_and_leaves_the_chain_empty(
    fresh: LoggedServe, tmp_path: Path
) -> None:
    script = _write(tmp_path, "0 C!W!0,R,U,0,1|1,L,U,0,2\n0 A!W!2,R,H,100,1\n30 I!!\n")
    process = _start_play(fresh, script)
    assert process.stdout is not None
    assert process.stdout.readline() == "0.000000 OK\n"
    assert process.stdout.readline() == "0.000000 OK\n"
    time.sleep(0.3)
    process.send_signal(signal.SIGINT)
    out, err = process.communicate(timeout=15)
    assert process.returncode == 130
    assert out == ""
    assert (
        err == "halfstep: interrupted after 2 of 3 lines: every motor stopped, the chain is empty\n"
    )
    first = still(fresh)
    assert first[0] > 0
    assert first[1] < 0
    assert first[2] == 0  # the queued set never started
    assert chain_is_empty(fresh)


def test_sigterm_is_a_ctrl_c(fresh: LoggedServe, tmp_path: Path) -> None:
    script = _write(tmp_path, "0 C!W!0,R,U,0,1\n30 I!!\n")
    process = _start_play(fresh, script)
    assert process.stdout is not None
    assert process.stdout.readline() == "0.000000 OK\n"
    process.send_signal(signal.SIGTERM)
    _, err = process.communicate(timeout=15)
    assert process.returncode == 130
    assert "every motor stopped" in err
    assert chain_is_empty(fresh)


def test_a_progress_bar_on_a_terminal(fresh: LoggedServe, tmp_path: Path) -> None:
    script = _write(tmp_path, "0 I!!\n0.6 I!!\n")
    leader, follower = pty.openpty()
    command = [sys.executable, "-m", "halfstep", "play", "--port", str(fresh.port), str(script)]
    try:
        process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=follower, text=True)
        os.close(follower)
        out, _ = process.communicate(timeout=15)
        shown = b""
        while True:
            try:
                chunk = os.read(leader, 65536)
            except OSError:
                break
            if not chunk:
                break
            shown += chunk
    finally:
        os.close(leader)
    assert process.returncode == 0
    assert out.splitlines()[1].startswith("0.600000 OK 0:0")
    text = shown.decode()
    assert "lines 1/2" in text
    assert re.search(r"\[#*\.*\] 0\.\d/0\.6 s  lines 1/2  0\.\d s left", text), text
    assert text.endswith("\r\x1b[K")  # the bar is gone at the end


def test_play_plot_shows_the_live_readings(fresh: LoggedServe, tmp_path: Path) -> None:
    script = _write(tmp_path, "0 C!W!0,R,H,200,1\n0.1 I!!\n0.3 I!!\n")
    done = _play(fresh, "--plot", str(tmp_path / "live.svg"), str(script))
    assert done.returncode == 0, done.stderr
    assert ET.parse(tmp_path / "live.svg").getroot().tag.endswith("svg")
    done = _play(fresh, "--plot", str(tmp_path / "live.csv"), str(script))
    rows = (tmp_path / "live.csv").read_text().splitlines()
    assert rows[-1].endswith(",200,0,0,0,0,0")


def test_no_server_is_a_clear_error(tmp_path: Path) -> None:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    script = _write(tmp_path, "0 I!!\n")
    command = [sys.executable, "-m", "halfstep", "play", "--port", str(port), str(script)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=30, check=False)
    assert done.returncode == 2
    assert f"cannot connect to 127.0.0.1:{port}" in done.stderr


def test_a_malformed_script_sends_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    script = _write(tmp_path, "0 I!!\nI!!\n")
    assert main(["play", "--port", "1", str(script)]) == 2
    assert capsys.readouterr() == (
        "",
        f"halfstep: {script}:2: expected '<seconds> <command>', got 'I!!'\n",
    )


def _hang_up_on_the_second_line(listener: socket.socket) -> None:
    """Answer the first line OK, then close without answering."""
    connection, _ = listener.accept()
    with connection:
        data = b""
        while data.count(b"\n") < 1:
            data += connection.recv(4096)
        connection.sendall(b"OK\n")
        while data.count(b"\n") < 2:
            chunk = connection.recv(4096)
            if not chunk:
                break
            data += chunk


def test_a_lost_connection_is_one_line_after_the_replies_that_came(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with socket.create_server(("127.0.0.1", 0)) as listener:
        port = listener.getsockname()[1]
        peer = threading.Thread(target=_hang_up_on_the_second_line, args=(listener,))
        peer.start()
        script = _write(tmp_path, "0 C!W!0,R,H,10,1\n0.05 I!!\n0.1 I!!\n")
        assert main(["play", "--port", str(port), str(script)]) == 2
        peer.join(10)
    out, err = capsys.readouterr()
    assert out == "0.000000 OK\n"
    assert err.startswith(f"halfstep: connection to 127.0.0.1:{port} lost")
