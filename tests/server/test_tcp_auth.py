"""The AUTH line over TCP (src/halfstep/server/gate.py), end to end.

Exact about replies, counters and the chain; time bounds are generous.
"""

from __future__ import annotations

import logging
import socket
import statistics
import time

import pytest

from halfstep.server.auth import (
    Authenticator,
    LimiterPolicy,
    StoredToken,
    TokenStore,
    hash_token,
    new_token,
)
from rigs.line_client import Client

from .conftest import TIMEOUT_S, ServeFn, ServerRig

ZEROS = "OK 0:0 1:0 2:0 3:0 4:0 5:0"
FAILED = "ERR authentication failed"
LOCKED = "ERR too many failed attempts from this address; try again later"
NOT_YET = "ERR not authenticated: the first line must be AUTH <token> (docs/protocol.md)"

GOOD = new_token()
OTHER = new_token()


def authenticator(
    *, trust_loopback: bool = False, policy: LimiterPolicy | None = None
) -> Authenticator:
    tokens = [
        StoredToken.parse("laptop", hash_token(GOOD), "test"),
        StoredToken.parse("phone", hash_token(OTHER), "test"),
    ]
    return Authenticator(
        TokenStore(tokens), trust_loopback=trust_loopback, policy=policy or LimiterPolicy()
    )


@pytest.fixture
def guarded(serve: ServeFn) -> ServerRig:
    return serve(auth=authenticator())


def test_no_line_before_auth_reaches_the_engine(serve: ServeFn) -> None:
    # A limit that does not engage here: this test is about the replies.
    guarded = serve(auth=authenticator(policy=LimiterPolicy(max_failures=99, max_delay=0.01)))
    client = guarded.connect()
    lines = [
        "I!!",
        "C!W!0,L,D,40,1",
        "A!W!1,R,H,10,1",
        "AUT",  # a truncated AUTH
        "auth",
        "AUTH",
        "AUTH ",
        f"AUTH {GOOD[:-1]}",
        f"AUTH {GOOD}x",
        f"AUTH  {GOOD}",
        f"AUTH {GOOD} extra",
        f"AUTH\t{GOOD}",
        "R!!",
    ]
    replies = client.ask(*lines)
    assert replies == [
        NOT_YET,
        NOT_YET,
        NOT_YET,
        NOT_YET,
        FAILED,
        FAILED,
        FAILED,
        FAILED,
        FAILED,
        FAILED,
        FAILED,
        FAILED,
        NOT_YET,
    ]
    # Binary garbage, an over-long line, a NUL: ERR each, the server stays up.
    client.send(b"\x00\xff\xfe\x80garbage\n" + b"x" * 5000 + b"\n" + b"AUTH \xff\x00\n")
    assert client.lines(3) == [NOT_YET, NOT_YET, FAILED]
    # Nothing moved, nothing queued; a good token opens the connection.
    assert client.ask(f"AUTH {GOOD}") == ["OK"]
    time.sleep(0.1)  # the base would have made about 100 half-steps by now
    assert client.ask("I!!") == [ZEROS]


def test_auth_then_commands_in_one_write_keep_their_order(guarded: ServerRig) -> None:
    client = guarded.connect()
    assert client.ask(f"AUTH {OTHER}", "I!!", "C!W!0,L,H,2,1000", "AUTH x", "C!!") == [
        "OK",
        ZEROS,
        "OK",
        # Once open, an AUTH line is an engine line like any other: refused.
        "ERR column 5: a space is not allowed: commands are printable ASCII only",
        "OK",
    ]


def test_an_auth_line_after_auth_goes_to_the_engine_and_is_not_logged(
    guarded: ServerRig, caplog: pytest.LogCaptureFixture
) -> None:
    client = guarded.connect()
    with caplog.at_level(logging.DEBUG):
        assert client.ask(f"AUTH {GOOD}", "I!!") == ["OK", ZEROS]
        (reply,) = client.ask(f"AUTH {OTHER}")
    assert reply.startswith("ERR ")
    assert GOOD not in caplog.text and OTHER not in caplog.text
    assert "authenticated as 'laptop'" in caplog.text


def test_a_wrong_token_is_logged_with_the_peer_never_the_token(
    guarded: ServerRig, caplog: pytest.LogCaptureFixture
) -> None:
    client = guarded.connect()
    wrong = new_token()
    with caplog.at_level(logging.DEBUG):
        assert client.ask(f"AUTH {wrong}") == [FAILED]
    failures = [r for r in caplog.records if "authentication failed" in r.getMessage()]
    assert len(failures) == 1
    assert failures[0].getMessage().startswith(client.name)
    assert wrong not in caplog.text


def test_loopback_is_trusted_by_the_setting(serve: ServeFn) -> None:
    rig = serve(auth=authenticator(trust_loopback=True))
    client = rig.connect()
    assert client.ask("I!!") == [ZEROS]
    # A client that always authenticates gets a true answer, and stays trusted.
    other = rig.connect()
    assert other.ask(f"AUTH {new_token()}", "I!!") == [FAILED, ZEROS]
    third = rig.connect()
    assert third.ask(f"AUTH {GOOD}", "I!!") == ["OK", ZEROS]
    assert rig.server.auth is not None
    names = {(p.name, p.via) for p in rig.server.auth.roster}
    assert ("laptop", "tcp") in names and ("local", "tcp") in names


def test_a_server_without_tokens_answers_auth_ok(serve: ServeFn) -> None:
    rig = serve(auth=Authenticator(TokenStore()))
    assert rig.connect().ask("AUTH anything", "I!!") == ["OK", ZEROS]
    assert rig.connect().ask("I!!") == [ZEROS]


def test_ten_thousand_wrong_tokens_engage_the_limit_and_slow_no_one_else(
    guarded: ServerRig, caplog: pytest.LogCaptureFixture
) -> None:
    friend = guarded.connect(source="127.0.0.1")
    assert friend.ask(f"AUTH {GOOD}") == ["OK"]

    def round_trips(count: int) -> list[float]:
        times = []
        for _ in range(count):
            start = time.perf_counter()
            assert friend.ask("I!!") == [ZEROS]
            times.append(time.perf_counter() - start)
        return times

    idle = statistics.median(round_trips(200))
    attacker = guarded.connect(source="127.0.0.2")
    wrong = [new_token() for _ in range(10_000)]
    started = time.monotonic()
    with caplog.at_level(logging.DEBUG):
        attacker.send("".join(f"AUTH {token}\n" for token in wrong))
        busy: list[float] = []
        replies: list[str] = []
        attacker.sock.setblocking(False)
        while len(replies) < len(wrong):
            busy.extend(round_trips(5))
            try:
                chunk = attacker.sock.recv(1 << 20)
            except BlockingIOError:
                continue
            assert chunk, "the attacker was disconnected"
            attacker._buffer += chunk
            *done, attacker._buffer = attacker._buffer.split(b"\n")
            replies.extend(line.decode() for line in done)
            assert time.monotonic() - started < 60, f"{len(replies)} replies in 60 s"
    elapsed = time.monotonic() - started
    assert replies[:8] == [FAILED] * 8
    assert replies[8:] == [LOCKED] * (len(wrong) - 8)
    assert elapsed < 30, elapsed  # the limit refuses without checking: quick
    # Others are not slowed: the median round trip during the flood.
    assert statistics.median(busy) < max(2 * idle, idle + 0.002), (idle, statistics.median(busy))
    # Even the right token is refused from that address now, not from others.
    attacker.sock.setblocking(True)
    attacker.sock.settimeout(TIMEOUT_S)
    assert attacker.ask(f"AUTH {GOOD}") == [LOCKED]
    assert guarded.connect(source="127.0.0.3").ask(f"AUTH {GOOD}") == ["OK"]
    # The first failure is logged with the peer, the rest of the interval are
    # summed (issue 19 F); no token ever.
    text = caplog.text
    assert not any(token in text for token in wrong)
    assert GOOD not in text
    failed = [
        r.getMessage() for r in caplog.records if r.getMessage().endswith("authentication failed")
    ]
    assert len(failed) == 1 and failed[0].startswith("127.0.0.2:")
    assert "refused for 60 s" in text
    assert friend.ask("I!!") == [ZEROS]


def test_a_connection_that_never_authenticates_is_closed(
    guarded: ServerRig, monkeypatch: pytest.MonkeyPatch
) -> None:
    # AUTH_TIMEOUT_S is read when the connection opens.
    from halfstep.server import gate

    monkeypatch.setattr(gate, "AUTH_TIMEOUT_S", 0.3)
    client = guarded.connect()
    assert client.rest() == b"ERR not authenticated in time; closing\n"


def test_a_client_that_never_reads_its_errs_is_dropped(serve: ServeFn) -> None:
    rig = serve(auth=authenticator(), max_output_bytes=4096)
    client = rig.connect(rcvbuf=4096)
    client.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
    rig.wait_clients(1)
    # Lines until it is dropped, not a fixed number: the kernel holds ERRs up
    # to the server socket's send buffer before the server's own buffer grows,
    # 3.9 MB here (50,000 ERRs, from 200 kB of lines); 800 kB of lines, as
    # this sent before, leaves little margin where TCP's buffers are larger.
    deadline = time.monotonic() + 25
    try:
        while rig.server.client_count and time.monotonic() < deadline:
            client.send(b"I!!\n" * 1000)
    except (BrokenPipeError, ConnectionResetError, TimeoutError):
        pass
    rig.wait_clients(0)


def test_lines_refused_before_auth_are_summed_up_per_host(
    serve: ServeFn, caplog: pytest.LogCaptureFixture
) -> None:
    rig = serve(auth=authenticator())
    with caplog.at_level(logging.INFO):
        for _ in range(2):  # two connections from one host: one sum
            client = rig.connect()
            client.send(b"I!!\n" * 25)
            assert client.lines(25) == [NOT_YET] * 25
        rig.stop()  # the sum is said at the latest when the server closes
    messages = [r.getMessage() for r in caplog.records]
    assert len([m for m in messages if m.endswith("line refused: not authenticated")]) == 1
    summed = [m for m in messages if m.startswith("49 more lines rejected from 127.0.0.1 ")]
    assert len(summed) == 1


def test_refused_and_rejected_lines_of_an_ipv6_host_make_one_sum(
    serve: ServeFn, caplog: pytest.LogCaptureFixture
) -> None:
    """The gate keyed its refusals by the bare address (``::1``), the server
    its rejections by the bracketed one (``[::1]``): one host, two sums."""
    try:
        probe = socket.create_server(("::1", 0), family=socket.AF_INET6)
    except OSError:
        pytest.skip("no IPv6 loopback here")
    probe.close()
    rig = serve(auth=authenticator(), host="::1")
    with caplog.at_level(logging.INFO):
        clients = []
        for _ in range(2):
            sock = socket.create_connection(rig.address[:2], timeout=TIMEOUT_S)
            client = Client(sock)
            rig.clients.append(client)
            clients.append(client)
        refused, authenticated = clients
        refused.send(b"I!!\n" * 5)
        assert refused.lines(5) == [NOT_YET] * 5
        authenticated.send(f"AUTH {GOOD}\n".encode() + b"C!W!0,L,T,40,1\n" * 5)
        replies = authenticated.lines(6)
        assert replies[0] == "OK" and all(r.startswith("ERR ") for r in replies[1:])
        rig.stop()
    messages = [r.getMessage() for r in caplog.records]
    full = [m for m in messages if "line refused" in m or ": rejected " in m]
    sums = [m for m in messages if " more lines rejected from " in m]
    assert len(full) == 1, full
    assert len(sums) == 1 and sums[0].startswith("9 more lines rejected from "), sums


def test_every_over_long_auth_line_is_a_failed_attempt_not_a_stray_line(serve: ServeFn) -> None:
    # An AUTH line too long to hold a token is answered as any wrong one,
    # whether it is the connection's first bytes or not: after blank lines,
    # or as a retry after a failure, and however the network cuts it.
    guarded = serve(auth=authenticator(policy=LimiterPolicy(max_failures=99, max_delay=0.01)))
    client = guarded.connect()
    long_auth = b"AUTH " + b"x" * 5000 + b"\n"
    client.send(b"\r\n\n")
    for start in range(0, len(long_auth), 3):
        client.send(long_auth[start : start + 3])
    assert client.lines(1) == [FAILED]
    client.send(b"AUTH wrong\n" + long_auth + b"auth\t" + b"y" * 5000 + b"\n")
    assert client.lines(3) == [FAILED, FAILED, FAILED]
    # A long line whose first word is not AUTH is no attempt.
    client.send(b"AUTHORIZE" + b"z" * 5000 + b"\n")
    assert client.lines(1) == [NOT_YET]
    assert client.ask(f"AUTH {GOOD}", "I!!") == ["OK", ZEROS]
