"""``halfstep send``: the replies printed, the exit statuses, the framing of its input."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator

import pytest

from halfstep.cli import send
from halfstep.cli.main import main
from halfstep.cli.send import READING_A_TERMINAL
from halfstep.client import Client
from halfstep.protocol import Overlong
from rigs.core_server import CoreServer

from . import ZERO, feed_stdin

UNIT_T = "ERR column 9: unit must be one of H, D, S, U, got 'T'\n"


def test_prints_each_reply_and_exits_0(
    server: CoreServer, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["send", "--port", str(server.port), "C!W!0,L,D,40,1", "I!!"]) == 0
    assert capsys.readouterr() == ("OK\nOK 0:-1 1:0 2:0 3:0 4:0 5:0\n", "")


def test_any_err_exits_1_and_every_reply_is_printed(
    server: CoreServer, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["send", "--port", str(server.port), "C!!", "C!W!0,L,T,40,1", "I!!"]) == 1
    assert capsys.readouterr() == ("OK\n" + UNIT_T + ZERO, "")


def test_reads_stdin_when_no_command_is_given(
    server: CoreServer, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    feed_stdin(monkeypatch, b"I!!\r\n\nC!!\nI!!")  # CRLF, a blank line, no final newline
    assert main(["send", "--port", str(server.port)]) == 0
    assert capsys.readouterr() == (ZERO + "OK\n" + ZERO, "")
    assert server.lines == [b"I!!", b"C!!", b"I!!"]


def test_at_a_terminal_it_says_that_it_reads_commands_from_it(server: CoreServer) -> None:
    main_fd, terminal = os.openpty()
    try:
        child = subprocess.Popen(
            [sys.executable, "-m", "halfstep", "send", "--port", str(server.port)],
            stdin=terminal,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        os.close(terminal)
        assert child.stderr is not None
        note = child.stderr.readline().decode()  # before any input: not a silent wait
        assert note == READING_A_TERMINAL + "\n"
        os.write(main_fd, b"I!!\n\x04")  # a line, then Ctrl-D
        out, err = child.communicate(timeout=30)
    finally:
        os.close(main_fd)
    assert (child.returncode, out, err) == (0, ZERO.encode(), b"")


def test_a_dash_reads_stdin_in_its_place(
    server: CoreServer, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    feed_stdin(monkeypatch, b"I!!\n")
    assert main(["send", "--port", str(server.port), "C!!", "-", "R!!"]) == 0
    assert capsys.readouterr().out == "OK\n" + ZERO + "OK\n"
    assert server.lines == [b"C!!", b"I!!", b"R!!"]


def test_an_argument_is_framed_like_the_wire(
    server: CoreServer, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["send", "--port", str(server.port), "I!!\nC!!\n", "", "I!!\r"]) == 0
    assert capsys.readouterr().out == ZERO + "OK\n" + ZERO
    assert server.lines == [b"I!!", b"C!!", b"I!!"]


def test_an_over_long_line_gets_the_servers_own_err(
    server: CoreServer, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    feed_stdin(monkeypatch, b"x" * 100_000 + b"\nI!!\n")
    assert main(["send", "--port", str(server.port)]) == 1
    assert capsys.readouterr().out == (
        "ERR line is longer than 4096 bytes; it was discarded up to its newline\n" + ZERO
    )
    assert server.lines == [Overlong(), b"I!!"]


def test_connection_refused_exits_2_with_a_clear_message(
    refused_port: int, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["send", "--port", str(refused_port), "I!!"]) == 2
    assert capsys.readouterr() == (
        "",
        f"halfstep: cannot connect to 127.0.0.1:{refused_port}: Connection refused; "
        "is 'halfstep serve' running?\n",
    )


def test_a_lost_connection_prints_what_came_then_exits_2(
    server: CoreServer, capsys: pytest.CaptureFixture[str]
) -> None:
    server.hang_up_on = b"R!!"
    assert main(["send", "--port", str(server.port), "I!!", "R!!", "I!!"]) == 2
    out, err = capsys.readouterr()
    assert out == ZERO
    assert err.startswith(f"halfstep: connection to {server.address} lost after 1 of 3 replies: ")


def test_no_reply_in_time_exits_2(server: CoreServer, capsys: pytest.CaptureFixture[str]) -> None:
    server.hold()
    assert main(["send", "--port", str(server.port), "--timeout", "0.2", "I!!"]) == 2
    assert capsys.readouterr() == (
        "",
        f"halfstep: no reply from {server.address} within 0.2 s (0 of 1 came); "
        "the connection is closed\n",
    )


def test_ctrl_c_exits_130(
    server: CoreServer, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    def interrupted(*args: object, **kwargs: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(Client, "send_many", interrupted)
    assert main(["send", "--port", str(server.port), "I!!"]) == 130
    assert capsys.readouterr() == ("", "halfstep: interrupted\n")


def test_help_has_examples_and_exit_statuses(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as raised:
        main(["send", "--help"])
    assert raised.value.code == 0
    out = capsys.readouterr().out
    assert "  halfstep send 'C!W!0,L,D,40,1' 'I!!'\n" in out
    assert "  printf 'C!W!0,L,D,40,1\\nI!!\\n' | halfstep send\n" in out
    assert "exit status: 0 when every reply is OK, 1 when any is ERR, 2 when the\n" in out


@pytest.mark.parametrize(
    ("option", "message"),
    [
        (["--port", "0"], "argument --port: a port is 1 to 65535, got 0"),
        (["--port", "http"], "argument --port: not a port number: 'http'"),
        (
            ["--timeout", "0"],
            "argument --timeout: a timeout is a positive number of seconds, got 0",
        ),
        (
            ["--timeout", "nan"],
            "argument --timeout: a timeout is a positive number of seconds, got nan",
        ),
    ],
)
def test_bad_options_exit_2(
    option: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as raised:
        main(["send", *option, "I!!"])
    assert raised.value.code == 2
    assert capsys.readouterr().err.endswith(f"halfstep send: error: {message}\n")


class Chunks:
    """A stream that returns its data a chunk per read, like a pipe."""

    def __init__(self, *chunks: bytes) -> None:
        self._chunks = list(chunks)

    def read1(self, size: int = -1, /) -> bytes:
        return self._chunks.pop(0) if self._chunks else b""


def test_stream_batches_frame_across_chunks_and_cap_the_batch() -> None:
    stream = Chunks(b"I!", b"!\nC!!\n\r\n", b"R!!\nI!!")
    assert list(send.stream_batches(stream, batch=2)) == [[b"I!!", b"C!!"], [b"R!!", b"I!!"]]
    assert list(send.stream_batches(Chunks(b"I!!\n" * 5), batch=2)) == [
        [b"I!!"] * 2,
        [b"I!!"] * 2,
        [b"I!!"],
    ]


@pytest.mark.timeout(10)
def test_a_live_pipe_is_sent_as_soon_as_no_more_input_is_ready() -> None:
    read_end, write_end = os.pipe()
    with open(read_end, "rb") as stream, open(write_end, "wb", buffering=0) as writer:
        batches: Iterator[list[bytes]] = send.stream_batches(stream)
        writer.write(b"I!!\nC!!\n")
        assert next(batches) == [b"I!!", b"C!!"]  # with the pipe still open
        writer.write(b"R!!\n")
        assert next(batches) == [b"R!!"]
        writer.close()
        assert list(batches) == []


def test_the_installed_command(server: CoreServer, refused_port: int) -> None:
    """The real entry point, in its own process: exit statuses and streams."""
    run = [sys.executable, "-m", "halfstep", "send"]
    done = subprocess.run(
        [*run, "--port", str(server.port), "I!!", "bogus"],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert (done.returncode, done.stdout, done.stderr) == (
        1,
        ZERO + "ERR column 1: motor must be one of 0, 1, 2, 3, 4, 5, A, got 'bogus'\n",
        "",
    )
    done = subprocess.run(
        [*run, "--port", str(refused_port)],
        input="I!!\n",
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert (done.returncode, done.stdout, done.stderr) == (
        2,
        "",
        f"halfstep: cannot connect to 127.0.0.1:{refused_port}: Connection refused; "
        "is 'halfstep serve' running?\n",
    )
