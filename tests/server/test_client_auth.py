"""The clients with a token: ``Client``, ``AsyncClient``, ``halfstep send`` and ``shell``."""

from __future__ import annotations

import asyncio
import io
import sys
from pathlib import Path

import pytest

from halfstep.cli.main import main
from halfstep.client import AsyncClient, Client, ConnectError
from halfstep.protocol.replies import format_reply
from halfstep.server.auth import Authenticator, StoredToken, TokenStore, hash_token, new_token

from .conftest import TIMEOUT_S, ServeFn, ServerRig

ZEROS = "OK 0:0 1:0 2:0 3:0 4:0 5:0"
TOKEN = new_token()


@pytest.fixture
def guarded(serve: ServeFn) -> ServerRig:
    tokens = TokenStore([StoredToken.parse("laptop", hash_token(TOKEN), "test")])
    return serve(auth=Authenticator(tokens, trust_loopback=False))


def test_the_blocking_client_sends_its_token_first(guarded: ServerRig) -> None:
    host, port = guarded.address
    with Client(host, port, TIMEOUT_S, token=TOKEN) as client:
        assert format_reply(client.send("I!!")) == ZEROS
        client.close()
        assert format_reply(client.send("I!!")) == ZEROS  # again on a new connection
    with pytest.raises(ConnectError, match=r"refused the token: authentication failed"):
        Client(host, port, TIMEOUT_S, token=new_token()).connect()
    # Without a token the server's ERR is the reply, and nothing ran.
    with Client(host, port, TIMEOUT_S) as bare:
        assert format_reply(bare.send("C!W!0,R,H,10,1")).startswith("ERR not authenticated")
    with pytest.raises(ValueError, match="one word"):
        Client(host, port, token="two words")


def test_the_asyncio_client_sends_its_token_first(guarded: ServerRig) -> None:
    host, port = guarded.address

    async def test() -> None:
        async with AsyncClient(host, port, TIMEOUT_S, token=TOKEN) as client:
            assert format_reply(await client.send("I!!")) == ZEROS
        with pytest.raises(ConnectError, match="refused the token"):
            await AsyncClient(host, port, TIMEOUT_S, token=new_token()).connect()

    asyncio.run(test())


def run_send(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], *args: str
) -> tuple[int, str, str]:
    monkeypatch.setattr(sys, "stdin", io.TextIOWrapper(io.BytesIO(b"")))
    status = main(["send", *args])
    out, err = capsys.readouterr()
    return status, out, err


def test_send_takes_the_token_from_the_environment_or_a_file(
    guarded: ServerRig,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
) -> None:
    port = str(guarded.address[1])
    monkeypatch.setenv("HALFSTEP_TOKEN", TOKEN)
    assert run_send(monkeypatch, capsys, "--port", port, "I!!") == (0, ZEROS + "\n", "")
    monkeypatch.delenv("HALFSTEP_TOKEN")
    token_file = tmp_path / "token"
    token_file.write_text(TOKEN + "\n")
    assert run_send(monkeypatch, capsys, "--port", port, "--token-file", str(token_file), "I!!")[
        :2
    ] == (0, ZEROS + "\n")
    token_file.write_text(new_token() + "\n")
    status, out, err = run_send(
        monkeypatch, capsys, "--port", port, "--token-file", str(token_file), "I!!"
    )
    assert (status, out) == (2, "")
    assert "refused the token: authentication failed" in err
    status, _, err = run_send(
        monkeypatch, capsys, "--port", port, "--token-file", str(tmp_path / "none"), "I!!"
    )
    assert status == 2 and "--token-file: cannot read" in err
    # No token at all: the server's own ERR, exit 1.
    status, out, _ = run_send(monkeypatch, capsys, "--port", port, "I!!")
    assert status == 1 and out.startswith("ERR not authenticated")


def test_send_help_names_the_token_and_tls_options(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["send", "--help"])
    text = capsys.readouterr().out
    for option in ("--tls", "--ca FILE", "--token-file FILE", "HALFSTEP_TOKEN"):
        assert option in text


def test_shell_takes_the_token_from_the_environment(
    guarded: ServerRig, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    port = str(guarded.address[1])
    monkeypatch.setenv("HALFSTEP_TOKEN", TOKEN)
    monkeypatch.setattr(sys, "stdin", io.TextIOWrapper(io.BytesIO(b"I!!\n")))
    assert main(["shell", "--port", port]) == 0
    assert capsys.readouterr().out == ZEROS + "\n"
    monkeypatch.setenv("HALFSTEP_TOKEN", new_token())
    monkeypatch.setattr(sys, "stdin", io.TextIOWrapper(io.BytesIO(b"I!!\n")))
    assert main(["shell", "--port", port]) == 2
    assert "refused the token: authentication failed" in capsys.readouterr().err
