"""The login in a real browser (Chromium): log in, jog, log out, jog refused.

A ``halfstep serve`` with a token and ``trust_loopback = false``, so the
browser on this machine is asked for the token like one on the network.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright.sync_api import BrowserContext, expect

from rigs.serve_process import LoggedServe


def ask(serve: LoggedServe, token: str, *lines: str) -> list[str]:
    with socket.create_connection(serve.tcp, timeout=10) as tcp:
        tcp.sendall("".join(f"{line}\n" for line in (f"AUTH {token}", *lines)).encode())
        data = b""
        while data.count(b"\n") < len(lines) + 1:
            chunk = tcp.recv(65536)
            assert chunk, "connection closed"
            data += chunk
    ok, *replies = data.decode().splitlines()
    assert ok == "OK"
    return replies


def counters(serve: LoggedServe, token: str) -> list[int]:
    (reply,) = ask(serve, token, "I!!")
    return [int(field.split(":")[1]) for field in reply.split()[1:]]


@pytest.fixture(scope="module")
def guarded(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[LoggedServe, str]]:
    folder = tmp_path_factory.mktemp("guarded")
    made = subprocess.run(
        [sys.executable, "-m", "halfstep", "token", "new", "laptop", "--file", str(folder / "t")],
        capture_output=True,
        text=True,
        check=True,
    )
    token = made.stdout.strip()
    config = folder / "arm.toml"
    config.write_text('[auth]\ntokens_file = "t"\ntrust_loopback = false\n')
    server = LoggedServe(folder / "serve.log", "--http-port", "0", "--config", str(config))
    try:
        yield server, token
    finally:
        assert server.stop() == 0, server.log
        assert token not in server.log


def ws_opens(page: object) -> str:
    script = """() => new Promise((resolve) => {
        const ws = new WebSocket('ws://' + location.host + '/ws?status=0');
        ws.onopen = () => { ws.send('C!W!0,R,H,50,1'); resolve('open'); };
        ws.onerror = () => resolve('refused');
    })"""
    return str(page.evaluate(script))  # type: ignore[attr-defined]


def test_log_in_jog_log_out_jog_refused(
    browser: BrowserContext, guarded: tuple[LoggedServe, str], tmp_path: Path
) -> None:
    serve, token = guarded
    page = browser.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda error: errors.append(str(error)))
    try:
        # Not logged in: the panel sends to the login.
        page.goto(serve.url)
        expect(page).to_have_url(serve.url + "login")
        page.fill("#token", token + "x")
        page.click("#login")
        expect(page.locator(".message")).to_contain_text("not accepted")
        page.fill("#token", token)
        page.click("#login")
        expect(page).to_have_url(serve.url)
        expect(page.locator("#conn")).to_have_attribute("data-state", "connected")
        expect(page.locator("#who")).to_contain_text("you: laptop")
        # Refreshed every few seconds: the panel's own socket shows soon.
        expect(page.locator("#who")).to_contain_text("laptop (web)", timeout=12_000)
        cookies = [c for c in browser.cookies() if c["name"] == "halfstep_session"]
        assert len(cookies) == 1
        assert cookies[0]["httpOnly"] is True and cookies[0]["sameSite"] == "Strict"
        assert page.evaluate("document.cookie") == ""  # HttpOnly: no script sees it

        # Jog: hold, watch the counter, let go.
        row = page.locator('#motor-rows tr[data-motor="0"]')
        row.locator('.jog-btn[data-dir="R"]').hover()
        page.mouse.down()
        deadline = time.monotonic() + 10
        while int(row.locator(".counter").inner_text()) < 20:
            assert time.monotonic() < deadline, "the counter did not move"
            time.sleep(0.02)
        page.mouse.up()
        expect(row).not_to_have_class("running")
        time.sleep(0.3)
        moved = counters(serve, token)
        assert moved[0] >= 20
        assert int(row.locator(".counter").inner_text()) == moved[0]

        # Log out: back to the login; the panel and its socket are gone.
        page.click("#logout button")
        expect(page).to_have_url(serve.url + "login?m=out")
        expect(page.locator(".message")).to_contain_text("logged out")
        assert [c for c in browser.cookies() if c["name"] == "halfstep_session"] == []
        page.goto(serve.url)
        expect(page).to_have_url(serve.url + "login")
        assert ws_opens(page) == "refused"
        time.sleep(0.3)
        assert counters(serve, token) == moved  # nothing moved
        assert errors == []
    finally:
        page.screenshot(path=str(tmp_path / "login.png"))
        page.close()
