"""``[auth]``: who may connect, the tokens and the web panel's sessions
(docs/server.md, "Security")."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from halfstep.config.table import Table

AUTH_KEYS = ("tokens", "tokens_file", "trust_loopback", "insecure", "session_hours")


@dataclass(frozen=True, slots=True)
class AuthSettings:
    """``[auth]``: who may connect (docs/server.md, "Security").

    ``tokens`` are inline ``name = "<hash>"`` entries, ``tokens_file`` a file
    of ``NAME HASH`` lines (``halfstep token new`` writes it), a path relative
    to the configuration file. ``insecure`` allows a non-loopback host with
    no token. ``session_hours`` is how long a web panel login lasts.
    """

    tokens: tuple[tuple[str, str], ...] = ()
    tokens_file: str | None = None
    trust_loopback: bool = True
    insecure: bool = False
    session_hours: int = 12


def read_auth(table: Table, base: Path) -> AuthSettings:
    d = AuthSettings()
    # Names are the user's own: a free-form table, not one of known keys.
    tokens = table.raw("tokens", {})
    if not isinstance(tokens, dict) or not all(isinstance(v, str) for v in tokens.values()):
        raise table.error(
            "tokens",
            'must be a table of name = "<hash>" entries '
            "(halfstep token new NAME --hash-only prints one)",
        )
    return AuthSettings(
        tuple(tokens.items()),
        table.path("tokens_file", base),
        table.flag("trust_loopback", d.trust_loopback),
        table.flag("insecure", d.insecure),
        table.integer("session_hours", d.session_hours, low=1, high=24 * 366),
    )
