"""Who may move the arm: tokens, the auth line, failure limits, sessions (docs/server.md).

How this works. A token is ``hs_`` and 43 random URL-safe characters (256
bits, ``secrets``). Only its hash is stored: PBKDF2-HMAC-SHA256 with a salt
of its own, written ``pbkdf2-sha256$<iterations>$<salt>$<hash>`` (base64).
The tokens are random, not chosen by people, so nothing can guess them from
the hash; the iterations are few, so a check costs well under a millisecond
and never stalls the event loop. A presented token is hashed with every
stored token's salt and compared with ``hmac.compare_digest``, always with
every token, so how long a check takes says nothing about which part was
wrong. Nothing here ever logs, formats or keeps a presented token.

The parts with time in them take it as an argument (``now`` in seconds, any
monotonic origin), so they are tested in virtual time:
- ``FailureLimiter``: failed attempts per peer address. The first few are
  answered at once, then each waits longer than the last, then the address is
  refused outright for a while;
- ``SessionStore``: the web panel's login sessions, each expiring.
"""

from __future__ import annotations

import base64
import binascii
import collections
import hashlib
import hmac
import ipaddress
import logging
import os
import re
import secrets
import stat
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from halfstep.errors import ConfigError, HalfstepError

log = logging.getLogger(__name__)

TOKEN_PREFIX = "hs_"
_TOKEN_BYTES = 32
# What a token may hold: what ``new_token`` makes, and a little slack.
_TOKEN = re.compile(r"[A-Za-z0-9_\-.~+/=]{1,256}")
# Token names: what shows in logs and on the panel.
TOKEN_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.@-]{0,39}")
_SCHEME = "pbkdf2-sha256"
_ITERATIONS = 1000
_SALT_BYTES = 16

# The connection-level line (docs/protocol.md, "Authentication").
AUTH_WORD = b"AUTH"


class TokenError(HalfstepError):
    """A tokens file or a token entry is wrong."""


# -- tokens and their hashes ----------------------------------------------------------


def new_token() -> str:
    """A fresh random token: print it once, store only ``hash_token`` of it."""
    return TOKEN_PREFIX + secrets.token_urlsafe(_TOKEN_BYTES)


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii").rstrip("=")


def _unb64(text: str) -> bytes:
    return base64.b64decode(text + "=" * (-len(text) % 4), validate=True)


def _derive(token: bytes, salt: bytes, iterations: int) -> bytes:
    return hashlib.pbkdf2_hmac("sha256", token, salt, iterations)


def hash_token(token: str, *, salt: bytes | None = None, iterations: int = _ITERATIONS) -> str:
    """The stored form of ``token``, with a salt of its own."""
    salt = secrets.token_bytes(_SALT_BYTES) if salt is None else salt
    digest = _derive(token.encode("ascii"), salt, iterations)
    return f"{_SCHEME}${iterations}${_b64(salt)}${_b64(digest)}"


@dataclass(frozen=True, slots=True)
class StoredToken:
    """One named token, hashed."""

    name: str
    salt: bytes
    iterations: int
    digest: bytes

    @classmethod
    def parse(cls, name: str, stored: str, where: str) -> StoredToken:
        if not TOKEN_NAME.fullmatch(name):
            raise TokenError(
                f"{where}: token name {name!r}: must be 1 to 40 letters, digits or _.@- "
                "starting with a letter or digit"
            )
        parts = stored.split("$")
        if len(parts) != 4 or parts[0] != _SCHEME:
            raise TokenError(
                f"{where}: token {name!r}: not a stored token hash ({_SCHEME}$...); "
                "make one with 'halfstep token new NAME' (a token itself is never stored)"
            )
        try:
            iterations = int(parts[1])
            salt, digest = _unb64(parts[2]), _unb64(parts[3])
        except (ValueError, binascii.Error):
            raise TokenError(f"{where}: token {name!r}: the hash is damaged") from None
        if not 1 <= iterations <= 10_000_000 or len(digest) != 32 or not salt:
            raise TokenError(f"{where}: token {name!r}: the hash is damaged")
        return cls(name, salt, iterations, digest)


class TokenStore:
    """The named tokens a server accepts."""

    def __init__(self, tokens: Iterable[StoredToken] = ()) -> None:
        self._tokens = tuple(tokens)

    def __len__(self) -> int:
        return len(self._tokens)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(token.name for token in self._tokens)

    def verify(self, presented: bytes | str) -> str | None:
        """The name of the token ``presented`` is, or ``None``.

        Every stored token is checked, whatever matched, and each in constant
        time; a malformed token is hashed all the same.
        """
        raw = presented.encode("utf-8", "replace") if isinstance(presented, str) else presented
        found: str | None = None
        for token in self._tokens:
            if hmac.compare_digest(_derive(raw, token.salt, token.iterations), token.digest):
                found = token.name if found is None else found
        return found


def read_tokens_file(path: str | Path) -> list[StoredToken]:
    """The tokens of a tokens file: ``NAME HASH`` lines, ``#`` comments.

    ``ConfigError`` if it cannot be read or a line is wrong; a WARNING if
    anyone but its owner may read or write it.
    """
    name = str(path)
    text = read_private(path, f"{name}: the tokens file", "the tokens", ConfigError)
    return parse_tokens(text, name)


def read_private(
    path: str | Path,
    where: str,
    secret: str,
    error: type[HalfstepError] = HalfstepError,
    logger: logging.Logger = log,
) -> str:
    """The text of a file that holds ``secret`` (the tokens, a password).

    ``error`` saying ``where`` if it cannot be read or is not UTF-8 (a
    byte-order mark some editors write first is no part of it); a WARNING if
    anyone but its owner may read or write it.
    """
    try:
        with open(path, encoding="utf-8-sig") as file:
            mode = os.fstat(file.fileno()).st_mode
            text = file.read()
    except OSError as failed:
        raise error(f"{where}: cannot read it: {failed.strerror or failed}") from None
    except UnicodeDecodeError:
        raise error(f"{where}: not UTF-8 text") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        logger.warning(
            "%s: its mode is %03o: others may read %s; make it readable by its owner only "
            "(chmod 600 %s)",
            where,
            stat.S_IMODE(mode),
            secret,
            path,
        )
    return text


def parse_tokens(text: str, where: str) -> list[StoredToken]:
    tokens: list[StoredToken] = []
    seen: set[str] = set()
    for number, line in enumerate(text.splitlines(), 1):
        words = line.split()
        if not words or words[0].startswith("#"):
            continue
        if len(words) != 2:
            raise ConfigError(f"{where}, line {number}: must be 'NAME HASH'")
        try:
            token = StoredToken.parse(words[0], words[1], f"{where}, line {number}")
        except TokenError as error:
            raise ConfigError(str(error)) from None
        if token.name in seen:
            raise ConfigError(f"{where}, line {number}: token {token.name!r} is there twice")
        seen.add(token.name)
        tokens.append(token)
    return tokens


def add_token_to_file(path: str | Path, name: str, stored: str) -> None:
    """Append ``NAME HASH`` to a tokens file, creating it readable by its owner only."""
    if not TOKEN_NAME.fullmatch(name):
        raise HalfstepError(
            f"token name {name!r}: must be 1 to 40 letters, digits or _.@- starting with a "
            "letter or digit"
        )
    existing = read_tokens_file(path) if Path(path).exists() else []
    if any(token.name == name for token in existing):
        raise HalfstepError(f"{path}: there is a token named {name!r} already; remove it first")
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o600)
    except OSError as error:
        raise HalfstepError(f"{path}: cannot write it: {error.strerror or error}") from None
    with os.fdopen(fd, "a", encoding="utf-8") as file:
        if file.tell() == 0:
            file.write("# halfstep tokens: NAME HASH; made by 'halfstep token new'\n")
        file.write(f"{name} {stored}\n")


def remove_token_from_file(path: str | Path, name: str) -> None:
    """Drop the token named ``name`` from a tokens file (its mode is kept)."""
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines(keepends=True)
    except OSError as error:
        raise HalfstepError(f"{path}: cannot read it: {error.strerror or error}") from None
    kept = [line for line in lines if line.split()[:1] != [name]]
    if len(kept) == len(lines):
        raise HalfstepError(f"{path}: no token named {name!r}")
    fd = os.open(path, os.O_WRONLY | os.O_TRUNC)
    with os.fdopen(fd, "w", encoding="utf-8") as file:
        file.writelines(kept)


# -- the auth line --------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class AuthLine:
    """An ``AUTH <token>`` line; ``token`` is ``None`` if the line is malformed."""

    token: bytes | None


def parse_auth_line(line: bytes) -> AuthLine | None:
    """``AuthLine`` if ``line`` is an auth line (well formed or not), else ``None``.

    An auth line is one whose first word is ``AUTH`` (any case). Well formed:
    that word, one space, the token. The command language has no space and no
    command starts with ``AUTH``, so the two can never be confused.
    """
    word, space, rest = line.partition(b" ")
    if word.split(b"\t", 1)[0].upper() != AUTH_WORD:
        return None
    if b"\t" in word or not space:
        return AuthLine(None)
    try:
        text = rest.decode("ascii")
    except UnicodeDecodeError:
        return AuthLine(None)
    return AuthLine(rest) if _TOKEN.fullmatch(text) else AuthLine(None)


def is_loopback_peer(host: str | None) -> bool:
    """Whether a peer address is this machine."""
    if not host:
        return False
    try:
        address = ipaddress.ip_address(host.split("%", 1)[0])
    except ValueError:
        return False
    if isinstance(address, ipaddress.IPv6Address) and address.ipv4_mapped is not None:
        address = address.ipv4_mapped
    return address.is_loopback


# -- failures per peer, in virtual time ---------------------------------------------


@dataclass(frozen=True, slots=True)
class Decision:
    """What to do with one attempt: refuse it now, or check it at ``at``."""

    refused: bool
    at: float = 0.0


@dataclass(slots=True)
class _Peer:
    failures: int = 0
    pending: int = 0
    next_at: float = 0.0
    locked_until: float = 0.0
    last: float = 0.0


@dataclass(frozen=True, slots=True)
class LimiterPolicy:
    """How failures are limited per peer address (defaults: docs/server.md)."""

    free: int = 3  # attempts answered at once (at least 1)
    first_delay: float = 0.05  # then each attempt waits this, doubled each time...
    max_delay: float = 2.0  # ...up to this
    max_failures: int = 8  # then the address is refused outright for...
    lockout: float = 60.0  # ...this long
    forget: float = 900.0  # failures older than this are forgotten
    max_peers: int = 10_000  # addresses remembered at once (the oldest go first)


class FailureLimiter:
    """Failed authentication attempts per peer address; pure, time passed in.

    ``begin(peer, now)`` for each attempt: refused (the address is locked
    out), or the time to check it at, later each time; then ``finish`` with
    the outcome. Attempts in flight count, so parallel connections from one
    address queue behind each other instead of racing.
    """

    def __init__(self, policy: LimiterPolicy = LimiterPolicy()) -> None:
        self.policy = policy
        self._peers: collections.OrderedDict[str, _Peer] = collections.OrderedDict()

    def _delay(self, failures: int) -> float:
        extra = failures - self.policy.free
        if extra < 0:
            return 0.0
        return min(self.policy.max_delay, self.policy.first_delay * 2.0**extra)

    def _peer(self, peer: str, now: float) -> _Peer:
        state = self._peers.get(peer)
        if state is not None and state.pending == 0 and now - state.last > self.policy.forget:
            state = None
        if state is None:
            state = _Peer(last=now)
            self._peers[peer] = state
            while len(self._peers) > self.policy.max_peers:
                self._peers.popitem(last=False)
        self._peers.move_to_end(peer)
        return state

    def locked(self, peer: str, now: float) -> bool:
        state = self._peers.get(peer)
        return state is not None and now < state.locked_until

    def begin(self, peer: str, now: float) -> Decision:
        state = self._peer(peer, now)
        state.last = now
        if now < state.locked_until:
            return Decision(refused=True)
        at = max(now, state.next_at)
        state.pending += 1
        # The next attempt waits as if this one failed.
        state.next_at = at + self._delay(state.failures + state.pending)
        return Decision(refused=False, at=at)

    def release(self, peer: str) -> None:
        """An attempt that ``begin`` let through will not be checked after all."""
        state = self._peers.get(peer)
        if state is not None:
            state.pending = max(0, state.pending - 1)

    def finish(self, peer: str, now: float, *, ok: bool) -> bool:
        """Record an attempt's outcome; return whether the address is now locked out."""
        state = self._peer(peer, now)
        state.pending = max(0, state.pending - 1)
        state.last = now
        if ok:
            state.failures = 0
            state.next_at = now
            return False
        state.failures += 1
        state.next_at = max(state.next_at, now + self._delay(state.failures))
        if state.failures >= self.policy.max_failures:
            state.failures = 0
            state.locked_until = now + self.policy.lockout
            state.next_at = state.locked_until
            return True
        return False

    def __len__(self) -> int:
        return len(self._peers)


# -- web sessions, in virtual time ----------------------------------------------------


@dataclass(slots=True)
class Session:
    name: str  # the token's
    expires: float
    id: str = field(repr=False, default="")


class SessionStore:
    """The web panel's logins: a random id (the cookie) for each, expiring."""

    def __init__(self, lifetime: float, max_sessions: int = 1000) -> None:
        self.lifetime = lifetime
        self._max = max_sessions
        self._sessions: collections.OrderedDict[str, Session] = collections.OrderedDict()

    def create(self, name: str, now: float) -> Session:
        session = Session(name, now + self.lifetime, secrets.token_urlsafe(32))
        self._sessions[session.id] = session
        while len(self._sessions) > self._max:
            self._sessions.popitem(last=False)
        return session

    def get(self, session_id: str, now: float) -> Session | None:
        session = self._sessions.get(session_id)
        if session is None:
            return None
        if now >= session.expires:
            del self._sessions[session_id]
            return None
        return session

    def delete(self, session_id: str) -> Session | None:
        return self._sessions.pop(session_id, None)

    def __len__(self) -> int:
        return len(self._sessions)


# -- who is connected ---------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class Presence:
    """One connected client: the name it goes by (a token's) and how it came."""

    name: str
    via: str  # "tcp" or "web"


class Roster:
    """Who is connected, for the panel: names only, never tokens."""

    def __init__(self) -> None:
        self._present: set[Presence] = set()

    def add(self, name: str, via: str) -> Presence:
        presence = Presence(name, via)
        self._present.add(presence)
        return presence

    def remove(self, presence: Presence | None) -> None:
        if presence is not None:
            self._present.discard(presence)

    def summary(self) -> list[dict[str, object]]:
        counts = collections.Counter((p.name, p.via) for p in self._present)
        return [
            {"name": name, "via": via, "count": count}
            for (name, via), count in sorted(counts.items())
        ]

    def __iter__(self) -> Iterator[Presence]:
        return iter(list(self._present))


# -- everything a server needs ------------------------------------------------------

LOCAL = "local"  # the name a trusted loopback client goes by
ANYONE = "anyone"  # the name on a server with no tokens


class Authenticator:
    """A server's tokens, its failure limiter, its sessions and who is connected.

    ``required`` is whether any token is configured: without one, everyone is
    let in (``serve`` allows that on loopback only, or with ``--insecure``).
    """

    def __init__(
        self,
        tokens: TokenStore,
        *,
        trust_loopback: bool = True,
        session_lifetime: float = 12 * 3600.0,
        policy: LimiterPolicy = LimiterPolicy(),
    ) -> None:
        self.tokens = tokens
        self.trust_loopback = trust_loopback
        self.limiter = FailureLimiter(policy)
        self.sessions = SessionStore(session_lifetime)
        self.roster = Roster()

    @property
    def required(self) -> bool:
        return len(self.tokens) > 0

    def trusted_name(self, host: str | None) -> str | None:
        """The name a peer at ``host`` goes by with no token, or ``None`` if it needs one."""
        if not self.required:
            return ANYONE
        if self.trust_loopback and is_loopback_peer(host):
            return LOCAL
        return None


def stored_tokens(inline: Mapping[str, str], where: str) -> list[StoredToken]:
    """The ``[auth.tokens]`` table's entries (``ConfigError`` if one is wrong)."""
    tokens = []
    for name, stored in inline.items():
        try:
            tokens.append(StoredToken.parse(name, stored, where))
        except TokenError as error:
            raise ConfigError(str(error)) from None
    return tokens
