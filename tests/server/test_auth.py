"""Tokens, the auth line, the failure limiter and sessions (src/halfstep/server/auth.py).

Pure parts, in virtual time: every delay and expiry is asserted exactly.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import pytest

from halfstep.errors import ConfigError, HalfstepError
from halfstep.server.auth import (
    Authenticator,
    FailureLimiter,
    LimiterPolicy,
    SessionStore,
    StoredToken,
    TokenStore,
    add_token_to_file,
    hash_token,
    is_loopback_peer,
    new_token,
    parse_auth_line,
    parse_tokens,
    read_tokens_file,
    remove_token_from_file,
)


def store(**tokens: str) -> TokenStore:
    return TokenStore(
        StoredToken.parse(name, hash_token(token), "test") for name, token in tokens.items()
    )


def test_new_tokens_are_long_random_and_distinct() -> None:
    tokens = {new_token() for _ in range(100)}
    assert len(tokens) == 100
    for token in tokens:
        assert token.startswith("hs_")
        assert len(token) == 3 + 43
        assert parse_auth_line(f"AUTH {token}".encode()) is not None


def test_a_stored_token_is_a_salted_hash_never_the_token() -> None:
    token = new_token()
    first, second = hash_token(token), hash_token(token)
    assert token not in first
    assert first != second  # a salt of its own each time
    assert first.startswith("pbkdf2-sha256$1000$")
    assert hash_token(token, salt=b"s" * 16) == hash_token(token, salt=b"s" * 16)


def test_verify_names_the_right_token_and_refuses_others() -> None:
    laptop, phone = new_token(), new_token()
    tokens = store(laptop=laptop, phone=phone)
    assert tokens.verify(laptop) == "laptop"
    assert tokens.verify(phone.encode()) == "phone"
    assert tokens.names == ("laptop", "phone")
    for wrong in ("", laptop[:-1], laptop + "x", phone.upper(), "AUTH " + laptop, "\x00\xff"):
        assert tokens.verify(wrong) is None
    assert TokenStore().verify(laptop) is None


@pytest.mark.parametrize(
    ("line", "token"),
    [
        (b"AUTH hs_abc", b"hs_abc"),
        (b"auth hs_abc", b"hs_abc"),
        (b"AUTH a-b_c.d~e+f/g=", b"a-b_c.d~e+f/g="),
    ],
)
def test_a_well_formed_auth_line(line: bytes, token: bytes) -> None:
    parsed = parse_auth_line(line)
    assert parsed is not None
    assert parsed.token == token


@pytest.mark.parametrize(
    "line", [b"AUTH", b"AUTH ", b"AUTH  x", b"AUTH x y", b"AUTH\tx", b"AUTH \xff\xfe", b"AUTH x\r"]
)
def test_a_malformed_auth_line_is_still_an_auth_line(line: bytes) -> None:
    parsed = parse_auth_line(line)
    assert parsed is not None
    assert parsed.token is None


@pytest.mark.parametrize("line", [b"I!!", b"AUT", b"AUTHX y", b" AUTH x", b"C!W!0,L,D,40,1", b""])
def test_other_lines_are_no_auth_line(line: bytes) -> None:
    assert parse_auth_line(line) is None


def test_loopback_peers() -> None:
    for host in ("127.0.0.1", "127.5.0.9", "::1", "::ffff:127.0.0.1"):
        assert is_loopback_peer(host), host
    for host in (
        "10.0.0.1",
        "::ffff:10.0.0.1",
        "192.168.1.2",
        "",
        None,
        "localhost",
        "fe80::1%eth0",
    ):
        assert not is_loopback_peer(host), host


def test_who_needs_a_token() -> None:
    with_tokens = Authenticator(store(laptop=new_token()))
    assert with_tokens.trusted_name("127.0.0.1") == "local"
    assert with_tokens.trusted_name("10.0.0.7") is None
    strict = Authenticator(store(laptop=new_token()), trust_loopback=False)
    assert strict.trusted_name("127.0.0.1") is None
    assert Authenticator(TokenStore()).trusted_name("10.0.0.7") == "anyone"


# -- the limiter, in virtual time ----------------------------------------------------

POLICY = LimiterPolicy(free=3, first_delay=0.05, max_delay=2.0, max_failures=8, lockout=60.0)


def fail(limiter: FailureLimiter, peer: str, now: float) -> float:
    """One failed attempt as early as allowed; the time it was checked at."""
    decision = limiter.begin(peer, now)
    assert not decision.refused
    limiter.finish(peer, decision.at, ok=False)
    return decision.at


def test_failures_wait_longer_and_longer_then_the_address_is_refused() -> None:
    limiter = FailureLimiter(POLICY)
    now, times = 0.0, []
    for _ in range(8):
        now = fail(limiter, "10.0.0.9", now)
        times.append(now)
    assert times == pytest.approx([0.0, 0.0, 0.0, 0.05, 0.15, 0.35, 0.75, 1.55])
    assert limiter.locked("10.0.0.9", 1.55)
    assert limiter.begin("10.0.0.9", 1.6).refused
    assert limiter.begin("10.0.0.9", 61.54).refused
    # Another address is not held up at all.
    assert limiter.begin("10.0.0.10", 1.6).at == 1.6
    # After the lockout, it starts over: the first attempts are free again.
    assert not limiter.locked("10.0.0.9", 61.56)
    assert fail(limiter, "10.0.0.9", 61.56) == 61.56


def test_a_success_forgets_the_failures() -> None:
    limiter = FailureLimiter(POLICY)
    now = 0.0
    for _ in range(6):
        now = fail(limiter, "p", now)
    decision = limiter.begin("p", now)
    assert decision.at == pytest.approx(now + 0.4)
    limiter.finish("p", decision.at, ok=True)
    assert limiter.begin("p", decision.at).at == decision.at


def test_attempts_in_flight_queue_behind_each_other() -> None:
    # Parallel connections from one address: each waits its turn.
    limiter = FailureLimiter(POLICY)
    slots = [limiter.begin("p", 0.0).at for _ in range(6)]
    assert slots == pytest.approx([0.0, 0.0, 0.0, 0.05, 0.15, 0.35])
    for _ in range(6):
        limiter.release("p")
    assert limiter.begin("p", 10.0).at == 10.0


def test_the_delay_is_capped() -> None:
    limiter = FailureLimiter(LimiterPolicy(free=1, first_delay=1.0, max_delay=2.0, max_failures=99))
    now = 0.0
    times = []
    for _ in range(5):
        now = fail(limiter, "p", now)
        times.append(now)
    assert times == [0.0, 1.0, 3.0, 5.0, 7.0]


def test_old_failures_are_forgotten_and_peers_are_bounded() -> None:
    limiter = FailureLimiter(LimiterPolicy(max_peers=3, forget=100.0))
    for _ in range(5):
        fail(limiter, "p", 0.0)
    assert limiter.begin("p", 0.16).at > 0.16
    limiter.release("p")
    assert limiter.begin("p", 200.0).at == 200.0  # forgotten
    for peer in ("a", "b", "c", "d"):
        limiter.begin(peer, 300.0)
    assert len(limiter) == 3


# -- sessions -------------------------------------------------------------------------


def test_sessions_expire_and_can_be_deleted() -> None:
    sessions = SessionStore(lifetime=3600.0)
    one = sessions.create("laptop", now=0.0)
    two = sessions.create("phone", now=0.0)
    assert len(one.id) >= 43 and one.id != two.id
    got = sessions.get(one.id, 3599.9)
    assert got is not None and got.name == "laptop"
    assert sessions.get(one.id, 3600.0) is None
    assert sessions.get(one.id, 0.0) is None  # expired is gone
    assert sessions.delete(two.id) is two
    assert sessions.get(two.id, 1.0) is None
    assert sessions.get("not-a-session", 1.0) is None


def test_sessions_are_bounded() -> None:
    sessions = SessionStore(lifetime=10.0, max_sessions=2)
    first = sessions.create("a", 0.0)
    sessions.create("b", 0.0)
    sessions.create("c", 0.0)
    assert len(sessions) == 2
    assert sessions.get(first.id, 1.0) is None


# -- the tokens file ----------------------------------------------------------------


def test_tokens_file_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "tokens"
    laptop = new_token()
    add_token_to_file(path, "laptop", hash_token(laptop))
    add_token_to_file(path, "phone", hash_token(new_token()))
    assert os.stat(path).st_mode & 0o777 == 0o600
    assert laptop not in path.read_text()
    tokens = TokenStore(read_tokens_file(path))
    assert tokens.names == ("laptop", "phone")
    assert tokens.verify(laptop) == "laptop"
    with pytest.raises(HalfstepError, match="already"):
        add_token_to_file(path, "laptop", hash_token(new_token()))
    remove_token_from_file(path, "laptop")
    assert TokenStore(read_tokens_file(path)).names == ("phone",)
    with pytest.raises(HalfstepError, match="no token named 'laptop'"):
        remove_token_from_file(path, "laptop")


def test_a_tokens_file_others_may_read_is_warned_about(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "tokens"
    add_token_to_file(path, "laptop", hash_token(new_token()))
    with caplog.at_level(logging.WARNING):
        read_tokens_file(path)
    assert caplog.records == []
    path.chmod(0o644)
    with caplog.at_level(logging.WARNING):
        read_tokens_file(path)
    assert "mode is 644" in caplog.text and "chmod 600" in caplog.text


def test_a_tokens_file_an_editor_saved_with_a_byte_order_mark_still_reads(tmp_path: Path) -> None:
    path = tmp_path / "tokens"
    laptop = new_token()
    path.write_text(f"laptop {hash_token(laptop)}\n", encoding="utf-8-sig")
    path.chmod(0o600)
    assert TokenStore(read_tokens_file(path)).verify(laptop) == "laptop"


def test_a_tokens_file_that_cannot_be_read_is_one_clear_error(tmp_path: Path) -> None:
    missing = tmp_path / "nope"
    with pytest.raises(ConfigError) as caught:
        read_tokens_file(missing)
    assert (
        str(caught.value)
        == f"{missing}: the tokens file: cannot read it: No such file or directory"
    )
    garbled = tmp_path / "garbled"
    garbled.write_bytes(b"laptop \xff\n")
    with pytest.raises(ConfigError, match=r"garbled: the tokens file: not UTF-8 text$"):
        read_tokens_file(garbled)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("laptop\n", "line 1: must be 'NAME HASH'"),
        ("laptop hs_plain_token\n", "not a stored token hash"),
        ("laptop pbkdf2-sha256$x$y$z\n", "the hash is damaged"),
        ("-bad pbkdf2-sha256$1$AA$AA\n", "token name '-bad'"),
    ],
)
def test_a_bad_tokens_file_says_where(text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_tokens(text, "tokens")


def test_a_name_twice_is_refused() -> None:
    stored = hash_token(new_token())
    with pytest.raises(ConfigError, match="line 3: token 'a' is there twice"):
        parse_tokens(f"# comment\na {stored}\na {stored}\n", "tokens")
