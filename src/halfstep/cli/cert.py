"""``halfstep cert new``: a self-signed certificate for a home lab (docs/server.md).

It runs the ``openssl`` command (Debian's ``openssl`` package; the command
lines are in docs/server.md, "TLS", to run by hand): an EC P-256 key and a
certificate valid for 825 days for this machine's names and addresses (its
host name, ``NAME.local``, localhost, 127.0.0.1, ::1, its interfaces'
addresses) and the names given; ``--only-names`` for the given ones alone.
The key is written readable by its owner only.
"""

from __future__ import annotations

import argparse
import ipaddress
import os
import shutil
import subprocess
import sys
from pathlib import Path

from halfstep.cli.common import EXIT_OK, subparser
from halfstep.errors import HalfstepError

DAYS = 825

_DESCRIPTION = (
    "Make a self-signed TLS certificate and key for 'halfstep serve' (with the openssl command)."
)


_EPILOG = """\
examples:
  halfstep cert new                       this machine's names and addresses
  halfstep cert new --name arm.example.org --name 203.0.113.7    and those too
  halfstep cert new --name arm.local --only-names --out /etc/halfstep

then in the configuration:
  [server]
  tls_cert = "cert.pem"
  tls_key = "key.pem"

and give clients the certificate to trust: halfstep send --ca cert.pem ...
"""


def add_parser(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparser(commands, "cert", _DESCRIPTION, _EPILOG)
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    new = actions.add_parser("new", help="write cert.pem and key.pem")
    new.add_argument(
        "--name",
        action="append",
        default=[],
        metavar="HOST",
        help="a host name or IP address clients use to reach the server (repeatable), added "
        "to this machine's: its host name and NAME.local, localhost, 127.0.0.1, ::1 and "
        "its interfaces' addresses",
    )
    new.add_argument(
        "--only-names",
        action="store_true",
        help="the certificate holds the --name names only, not this machine's",
    )
    new.add_argument("--out", default=".", metavar="DIR", help="where to write (default .)")
    new.add_argument("--force", action="store_true", help="overwrite existing files")
    parser.set_defaults(handler=run_command)


def machine_names() -> list[str]:
    """The names and addresses a client on the network may reach this machine by."""
    import socket

    from halfstep.server.interfaces import interface_addresses

    names = []
    host = socket.gethostname()
    if _is_dns_name(host):
        names.append(host)
        if "." not in host:
            names.append(f"{host}.local")  # mDNS (avahi, Raspberry Pi OS's default)
    names += ["localhost", *interface_addresses(socket.AF_INET)]
    names += interface_addresses(socket.AF_INET6)
    return names


def certificate_names(given: list[str], *, only_given: bool) -> list[str]:
    """The given names first (the first is the subject's CN), then this machine's, once each."""
    if only_given and not given:
        raise HalfstepError("--only-names needs at least one --name")
    names: list[str] = []
    for name in given if only_given else [*given, *machine_names()]:
        if name not in names:
            names.append(name)
    return names


def _is_dns_name(name: str) -> bool:
    return bool(name) and not any(c in name for c in ",: /\\\n")


def subject_alt_names(names: list[str]) -> str:
    """``subjectAltName`` for openssl: ``DNS:`` or ``IP:`` for each name."""
    entries = []
    for name in names:
        try:
            ipaddress.ip_address(name)
            entries.append(f"IP:{name}")
        except ValueError:
            if not _is_dns_name(name):
                raise HalfstepError(f"--name {name!r}: not a host name or address") from None
            entries.append(f"DNS:{name}")
    return "subjectAltName=" + ",".join(entries)


def run_command(args: argparse.Namespace) -> int:
    names = certificate_names(args.name, only_given=args.only_names)
    san = subject_alt_names(names)
    openssl = shutil.which("openssl")
    if openssl is None:
        raise HalfstepError(
            "the openssl command is not installed (apt-get install openssl); "
            "or see 'halfstep docs server', TLS"
        )
    out = Path(args.out)
    cert, key = out / "cert.pem", out / "key.pem"
    for path in (cert, key):
        if path.exists() and not args.force:
            raise HalfstepError(f"{path} exists; pass --force to overwrite it")
    out.mkdir(parents=True, exist_ok=True)
    # The key file exists with mode 600 before openssl writes into it.
    os.close(os.open(key, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600))
    os.chmod(key, 0o600)
    command = [
        openssl, "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
        "-nodes", "-keyout", str(key), "-out", str(cert), "-days", str(DAYS),
        "-subj", f"/CN={names[0]}", "-addext", san,
    ]  # fmt: skip
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        last = (result.stderr.strip().splitlines() or ["failed"])[-1]
        raise HalfstepError(f"openssl: {last}")
    print(f"halfstep: wrote {cert} and {key} (valid {DAYS} days for {', '.join(names)})",
          file=sys.stderr)  # fmt: skip
    return EXIT_OK
