"""TLS on the TCP port and the web panel; ``halfstep cert new`` (src/halfstep/tls.py)."""

from __future__ import annotations

import asyncio
import ipaddress
import os
import socket
import ssl
import subprocess
import sys
import time
from pathlib import Path

import aiohttp
import pytest

from halfstep.certnames import certificate_names
from halfstep.client import AsyncClient, Client, ConnectError
from halfstep.config import HttpSettings, ServerSettings
from halfstep.errors import ConfigError, HalfstepError
from halfstep.protocol.arm import DEFAULT_ARM
from halfstep.protocol.replies import format_reply
from halfstep.realtime import LocalExecutor, StepClock
from halfstep.server.auth import Authenticator, StoredToken, TokenStore, hash_token, new_token
from halfstep.server.interfaces import interface_addresses
from halfstep.server.security import Security
from halfstep.tls import client_context, server_context
from halfstep.web import WebServer, make_app

from .conftest import TIMEOUT_S, ServeFn

ZEROS = "OK 0:0 1:0 2:0 3:0 4:0 5:0"
TOKEN = new_token()


@pytest.fixture(scope="module")
def pem(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, str]:
    """A self-signed certificate for 127.0.0.1 and localhost, by ``halfstep cert new``."""
    folder = tmp_path_factory.mktemp("tls")
    result = subprocess.run(
        [sys.executable, "-m", "halfstep", "cert", "new", "--name", "localhost",
         "--name", "127.0.0.1", "--out", str(folder)],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    return str(folder / "cert.pem"), str(folder / "key.pem")


def auth() -> Authenticator:
    tokens = TokenStore([StoredToken.parse("laptop", hash_token(TOKEN), "test")])
    return Authenticator(tokens, trust_loopback=False)


def test_cert_new_writes_a_certificate_and_a_private_key(pem: tuple[str, str]) -> None:
    cert, key = pem
    assert os.stat(key).st_mode & 0o777 == 0o600
    assert Path(cert).read_text().startswith("-----BEGIN CERTIFICATE-----")
    assert "PRIVATE KEY" in Path(key).read_text()
    server_context(cert, key)  # a pair that goes together
    again = subprocess.run(
        [sys.executable, "-m", "halfstep", "cert", "new", "--out", str(Path(cert).parent)],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert again.returncode == 2 and "exists; pass --force" in again.stderr


def test_a_trusting_client_works_an_untrusting_one_does_not_connect(
    serve: ServeFn, pem: tuple[str, str]
) -> None:
    cert, key = pem
    rig = serve(auth=auth(), ssl=server_context(cert, key))
    host, port = rig.address
    with Client(host, port, TIMEOUT_S, token=TOKEN, ca_file=cert) as client:
        assert format_reply(client.send("I!!")) == ZEROS
        replies = client.send_many(["I!!"] * 3000)  # many TLS records at once
        assert {format_reply(reply) for reply in replies} == {ZEROS}
    with pytest.raises(ConnectError, match="certificate is not trusted"):
        Client(host, port, TIMEOUT_S, token=TOKEN, tls=True).connect()
    with pytest.raises(ConnectError, match="refused the token: authentication failed"):
        Client(host, port, TIMEOUT_S, token=new_token(), ca_file=cert).connect()
    # The raw socket: the handshake fails with the system's CAs.
    with (
        socket.create_connection((host, port), timeout=TIMEOUT_S) as raw,
        pytest.raises(ssl.SSLCertVerificationError),
    ):
        ssl.create_default_context().wrap_socket(raw, server_hostname=host)


def test_the_asyncio_client_over_tls(serve: ServeFn, pem: tuple[str, str]) -> None:
    cert, key = pem
    rig = serve(auth=auth(), ssl=server_context(cert, key))
    host, port = rig.address

    async def test() -> None:
        async with AsyncClient(host, port, TIMEOUT_S, token=TOKEN, ca_file=cert) as client:
            assert format_reply(await client.send("I!!")) == ZEROS
        with pytest.raises(ConnectError, match="certificate is not trusted"):
            await AsyncClient(host, port, TIMEOUT_S, token=TOKEN, tls=True).connect()
        with pytest.raises(ConnectError, match="refused the token"):
            await AsyncClient(host, port, TIMEOUT_S, token="hs_wrong", ca_file=cert).connect()

    asyncio.run(test())


def test_plain_tcp_to_a_tls_port_gets_no_command_through(
    serve: ServeFn, pem: tuple[str, str]
) -> None:
    cert, key = pem
    # Even a trusted (loopback) client: TLS comes before anything.
    rig = serve(
        auth=Authenticator(auth().tokens, trust_loopback=True), ssl=server_context(cert, key)
    )
    with socket.create_connection(rig.address, timeout=TIMEOUT_S) as plain:
        data = b""
        try:
            plain.sendall(b"C!W!0,R,H,100,1\nI!!\n")
            while chunk := plain.recv(4096):
                data += chunk
        except OSError:  # reset, or a broken pipe: the server dropped it
            pass
    assert b"OK" not in data
    time.sleep(0.1)  # the base would have made about 100 half-steps by now
    with Client(*rig.address, TIMEOUT_S, ca_file=cert) as client:
        assert format_reply(client.send("I!!")) == ZEROS


def test_the_panel_over_tls_has_a_secure_cookie_and_wss(
    step_clock: StepClock, pem: tuple[str, str]
) -> None:
    cert, key = pem
    security = Security(auth(), server_context(cert, key))
    server = ServerSettings(host="127.0.0.1", port=0)
    app = make_app(step_clock, DEFAULT_ARM, HttpSettings(port=0), server, security=security)
    web = WebServer(app)

    async def test() -> None:
        step_clock.start()
        await web.start()
        try:
            url = web.url
            assert url.startswith("https://127.0.0.1:")
            trusted = client_context(cert)
            async with aiohttp.ClientSession(cookie_jar=aiohttp.CookieJar(unsafe=True)) as s:
                origin = url.rstrip("/")
                response = await s.post(
                    url + "login", data={"token": TOKEN}, ssl=trusted,
                    headers={"Origin": origin}, allow_redirects=False,
                )  # fmt: skip
                cookie = response.headers["Set-Cookie"]
                assert "Secure" in cookie and "HttpOnly" in cookie
                wss = url.replace("https://", "wss://") + "ws?status=0"
                async with s.ws_connect(wss, ssl=trusted, headers={"Origin": origin}) as ws:
                    await ws.send_str("I!!")
                    message = await ws.receive(TIMEOUT_S)
                    assert message.data == ZEROS
                with pytest.raises(aiohttp.ClientConnectorCertificateError):
                    await s.get(url, ssl=ssl.create_default_context())
        finally:
            await web.close()
            await step_clock.close("test over")

    asyncio.run(test())


@pytest.fixture
def step_clock() -> StepClock:
    """A step clock with the robot in this process; the test starts it in its loop."""
    from halfstep.robots import SimRobot, StepTimer

    executor = LocalExecutor(StepTimer(SimRobot(time.monotonic_ns)), time.monotonic_ns)
    executor.open()
    return StepClock(DEFAULT_ARM, executor)


def test_the_readme_remote_setup(tmp_path: Path) -> None:
    """README, "From another machine": the four commands (the laptop is this machine)."""
    import os
    import re

    from rigs.serve_process import Serve

    def halfstep(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, "-m", "halfstep", *args],
            capture_output=True, text=True, timeout=60, check=False, cwd=tmp_path,
            env={**os.environ, **(env or {})}, stdin=subprocess.DEVNULL,
        )  # fmt: skip

    made = halfstep("token", "new", "laptop", "--file", "tokens")
    assert made.returncode == 0, made.stderr
    token = made.stdout.strip()
    # The README's own name: the certificate holds 127.0.0.1 too (issue 18, item 4).
    assert halfstep("cert", "new", "--name", "arm.local").returncode == 0
    process = Serve(
        "--host", "0.0.0.0", "--tokens-file", str(tmp_path / "tokens"),
        "--tls-cert", str(tmp_path / "cert.pem"), "--tls-key", str(tmp_path / "key.pem"),
        "--port", "0", "--http-port", "0", "--realtime", "off",
    )  # fmt: skip
    try:
        line = process.wait_log(r"serving on 0\.0\.0\.0:(\d+).*web panel (https://\S+)")
        assert "1 token(s)" in process.log[-1] and "TLS" in process.log[-1]
        assert not any("no TLS" in entry for entry in process.log)
        port = line[1]
        sent = halfstep(
            "send", "--host", "127.0.0.1", "--port", port, "--ca", "cert.pem", "I!!",
            env={"HALFSTEP_TOKEN": token},
        )  # fmt: skip
        assert (sent.returncode, sent.stdout) == (0, ZEROS + "\n"), sent.stderr
        untrusting = halfstep("send", "--port", port, "--tls", "I!!", env={"HALFSTEP_TOKEN": token})
        assert untrusting.returncode == 2
        assert re.search(r"certificate is not trusted .*--ca FILE", untrusting.stderr)
        assert process.stop(2) == 0
        assert token not in "\n".join(process.log)
    finally:
        process.close()


@pytest.fixture(scope="module")
def bad_files(pem: tuple[str, str], tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """Files that are not what they are given as: each names itself."""
    folder = tmp_path_factory.mktemp("bad")
    other = folder / "other"
    made = subprocess.run(
        [sys.executable, "-m", "halfstep", "cert", "new", "--out", str(other)],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert made.returncode == 0, made.stderr
    (folder / "notes.txt").write_text("not a certificate\n")
    (folder / "unreadable.pem").write_text(Path(pem[0]).read_text())
    (folder / "unreadable.pem").chmod(0)
    encrypted = subprocess.run(
        ["openssl", "pkey", "-in", pem[1], "-aes256", "-passout", "pass:secret",
         "-out", str(folder / "encrypted.pem")],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert encrypted.returncode == 0, encrypted.stderr
    return {
        "cert": pem[0], "key": pem[1], "missing": str(folder / "missing.pem"),
        "text": str(folder / "notes.txt"), "folder": str(folder),
        "unreadable": str(folder / "unreadable.pem"), "encrypted": str(folder / "encrypted.pem"),
        "other key": str(other / "key.pem"),
    }  # fmt: skip


SERVER_FILE_ERRORS = [
    ("missing", "key", "TLS: cannot read the certificate {missing}: no such file"),
    ("cert", "missing", "TLS: cannot read the key {missing}: no such file"),
    ("folder", "key", "TLS: cannot read the certificate {folder}: is a directory"),
    ("unreadable", "key", "TLS: cannot read the certificate {unreadable}: permission denied"),
    ("cert", "unreadable", "TLS: cannot read the key {unreadable}: permission denied"),
    ("text", "key", "TLS: the certificate {text} is not a PEM certificate"),
    ("key", "key", "TLS: the certificate {key} is not a PEM certificate"),
    ("cert", "text", "TLS: the key {text} is not a PEM private key"),
    ("cert", "cert", "TLS: the key {cert} is not a PEM private key"),
    ("cert", "other key",
     "TLS: the key {other key} is not the private key of the certificate {cert}"),
    ("cert", "encrypted", "TLS: the key {encrypted} is encrypted with a passphrase; serve needs it "
     "plain (openssl pkey -in {encrypted} -out plain-key.pem)"),
]  # fmt: skip


@pytest.mark.parametrize(("cert", "key", "message"), SERVER_FILE_ERRORS)
def test_every_server_tls_file_error_names_the_file(
    bad_files: dict[str, str], cert: str, key: str, message: str
) -> None:
    if "unreadable" in (cert, key) and os.geteuid() == 0:
        pytest.skip("root reads a file of mode 000")
    with pytest.raises(ConfigError) as caught:
        server_context(bad_files[cert], bad_files[key])
    assert str(caught.value) == message.format_map(bad_files)


CA_FILE_ERRORS = [
    ("missing", "cannot read the CA file {missing}: no such file"),
    ("folder", "cannot read the CA file {folder}: is a directory"),
    ("text", "the CA file {text} holds no PEM certificate"),
    ("key", "the CA file {key} holds no PEM certificate"),
]


@pytest.mark.parametrize(("ca", "message"), CA_FILE_ERRORS)
def test_every_ca_file_error_names_the_file(
    bad_files: dict[str, str], ca: str, message: str
) -> None:
    with pytest.raises(HalfstepError) as caught:
        client_context(bad_files[ca])
    assert str(caught.value) == message.format_map(bad_files)


def test_serve_with_a_missing_certificate_names_it_and_starts_nothing(
    bad_files: dict[str, str],
) -> None:
    """Issue 18, item 5: it said ``TLS: cannot read None: no such file``."""
    result = subprocess.run(
        [sys.executable, "-m", "halfstep", "serve", "--host", "127.0.0.1", "--port", "0",
         "--no-http", "--tls-cert", "missing.pem", "--tls-key", bad_files["key"]],
        capture_output=True, text=True, timeout=60, check=False, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert (result.returncode, result.stderr) == (
        2,
        "halfstep: TLS: cannot read the certificate missing.pem: no such file\n",
    )


def make_cert(folder: Path, *args: str) -> tuple[str, str]:
    result = subprocess.run(
        [sys.executable, "-m", "halfstep", "cert", "new", "--out", str(folder), *args],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    return str(folder / "cert.pem"), str(folder / "key.pem")


def names_in(cert: str) -> list[str]:
    return certificate_names(ssl.PEM_cert_to_DER_cert(Path(cert).read_text()))


def test_cert_new_adds_the_names_given_to_the_machines(tmp_path: Path) -> None:
    """Issue 18, item 4: ``--name arm.local`` replaced localhost and 127.0.0.1."""
    cert, _ = make_cert(tmp_path / "added", "--name", "arm.local", "--name", "192.0.2.99")
    names = names_in(cert)
    assert names[:2] == ["arm.local", "192.0.2.99"]  # the first is the CN too
    host = socket.gethostname()
    assert {host, "localhost", "127.0.0.1", "::1"} <= set(names)
    assert set(interface_addresses(socket.AF_INET) + interface_addresses(socket.AF_INET6)) <= set(
        names
    )
    assert names.index("::1") == len(names) - 1 and len(set(names)) == len(names)
    only, _ = make_cert(tmp_path / "only", "--name", "arm.local", "--only-names")
    assert names_in(only) == ["arm.local"]
    refused = subprocess.run(
        [sys.executable, "-m", "halfstep", "cert", "new", "--only-names", "--out",
         str(tmp_path / "none")],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert (refused.returncode, refused.stderr) == (
        2, "halfstep: --only-names needs at least one --name\n"
    )  # fmt: skip
    assert not (tmp_path / "none").exists()


def test_certificate_names_reads_the_alt_names_and_rejects_broken_bytes(
    pem: tuple[str, str], tmp_path: Path
) -> None:
    names = names_in(pem[0])
    assert names[:2] == ["localhost", "127.0.0.1"]
    decode = getattr(ssl._ssl, "_test_decode_cert", None)  # type: ignore[attr-defined]
    if decode is not None:  # the stdlib's own reader, where it has one, agrees
        alt = [value for _, value in decode(pem[0])["subjectAltName"]]
        assert [str(ipaddress.ip_address(v)) if ":" in v or v[0].isdigit() else v
                for v in alt] == names  # fmt: skip
    der = ssl.PEM_cert_to_DER_cert(Path(pem[0]).read_text())
    for end in range(len(der)):  # every truncation: a ValueError, never another error
        with pytest.raises(ValueError):
            certificate_names(der[:end])
    # No subjectAltName: the subject's CN.
    bare = tmp_path / "bare.pem"
    made = subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
         "-nodes", "-keyout", str(tmp_path / "k.pem"), "-out", str(bare), "-days", "1",
         "-subj", "/O=lab/CN=arm.local"],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert made.returncode == 0, made.stderr
    assert names_in(str(bare)) == ["arm.local"]


MISMATCH = (
    "cannot connect to 127.0.0.1:{port}: the server's certificate is for localhost, not "
    "127.0.0.1; make one with 'halfstep cert new --name 127.0.0.1', or connect by one of "
    "those names"
)
WRONG_CA = (
    "cannot connect to 127.0.0.1:{port}: the server's certificate is not trusted (self-signed "
    "certificate): the CA file {ca} is neither that certificate nor the CA that signed it; "
    "pass the server's own certificate (its tls_cert file)"
)


def test_an_untrusted_certificate_says_which_names_it_holds_or_which_file_was_wrong(
    serve: ServeFn, tmp_path: Path
) -> None:
    """Issue 18, item 4: over real TLS, the blocking and asyncio clients and ``send``."""
    cert, key = make_cert(tmp_path / "server", "--name", "localhost", "--only-names")
    other, _ = make_cert(tmp_path / "other", "--name", "127.0.0.1", "--only-names")
    rig = serve(auth=auth(), ssl=server_context(cert, key))
    host, port = rig.address
    mismatch = MISMATCH.format(port=port)
    wrong_ca = WRONG_CA.format(port=port, ca=other)
    for ca, expected in ((cert, mismatch), (other, wrong_ca)):
        with pytest.raises(ConnectError) as caught:
            Client(host, port, TIMEOUT_S, token=TOKEN, ca_file=ca).connect()
        assert str(caught.value) == expected

        async def connect(ca: str = ca) -> None:
            await AsyncClient(host, port, TIMEOUT_S, token=TOKEN, ca_file=ca).connect()

        with pytest.raises(ConnectError) as caught:
            asyncio.run(connect())
        assert str(caught.value) == expected
        sent = subprocess.run(
            [sys.executable, "-m", "halfstep", "send", "--host", host, "--port", str(port),
             "--ca", ca, "I!!"],
            capture_output=True, text=True, timeout=60, check=False, stdin=subprocess.DEVNULL,
            env={**os.environ, "HALFSTEP_TOKEN": TOKEN},
        )  # fmt: skip
        assert (sent.returncode, sent.stdout, sent.stderr) == (2, "", f"halfstep: {expected}\n")
    # By the name it holds, the same certificate works.
    with Client("localhost", port, TIMEOUT_S, token=TOKEN, ca_file=cert) as client:
        assert format_reply(client.send("I!!")) == ZEROS
