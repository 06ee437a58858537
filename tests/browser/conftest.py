"""A real ``halfstep serve`` and Debian's Chromium, headless, for the panel tests.

The browser is Debian's ``chromium`` package (``make test`` installs it),
driven by Playwright's sync API; Playwright's own browser downloads are never
used. Tests skip, saying why, only when ``/usr/bin/chromium`` is missing.
One server and one browser serve the whole module; each test gets a new page
and starts from a stopped arm with counters at 0.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from rigs.serve_process import LoggedServe

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
ROOT = Path(__file__).parents[2]
ARTIFACTS = ROOT / "test-artifacts"

if not os.access(CHROMIUM, os.X_OK):
    pytest.skip(
        f"Debian's chromium is not installed ({CHROMIUM}); `make test` installs it "
        "(apt-get install chromium)",
        allow_module_level=True,
    )

from playwright.sync_api import (  # noqa: E402
    BrowserContext,
    Locator,
    Page,
    expect,
    sync_playwright,
)


@dataclass
class Panel:
    page: Page
    serve: LoggedServe
    errors: list[str]

    def row(self, motor: int) -> Locator:
        return self.page.locator(f'#motor-rows tr[data-motor="{motor}"]')

    def counter(self, motor: int) -> int:
        return int(self.row(motor).locator(".counter").inner_text())


@pytest.fixture(scope="module")
def serve(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LoggedServe]:
    server = LoggedServe(tmp_path_factory.mktemp("serve") / "serve.log", "--http-port", "0")
    try:
        yield server
    finally:
        assert server.stop() == 0, server.log


@pytest.fixture(scope="module")
def browser(tmp_path_factory: pytest.TempPathFactory) -> Iterator[BrowserContext]:
    profile = tmp_path_factory.mktemp("chromium-profile")  # a fresh user-data dir
    with sync_playwright() as playwright:
        context = playwright.chromium.launch_persistent_context(
            str(profile),
            executable_path=CHROMIUM,
            args=CHROMIUM_ARGS,
            headless=True,
            viewport={"width": 1360, "height": 900},
        )
        context.set_default_timeout(10_000)
        try:
            yield context
        finally:
            context.close()


def open_panel(browser: BrowserContext, serve: LoggedServe) -> Panel:
    page = browser.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda error: errors.append(str(error)))
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.goto(serve.url)
    expect(page.locator("#conn")).to_have_attribute("data-state", "connected")
    expect(page.locator('#motor-rows tr[data-motor="0"] .motor-name')).to_have_text("base")
    return Panel(page, serve, errors)


@pytest.fixture
def panel(browser: BrowserContext, serve: LoggedServe) -> Iterator[Panel]:
    assert serve.ask("C!W!A,N,S,0,1", "C!!") == ["OK", "OK"]
    opened = open_panel(browser, serve)
    try:
        yield opened
        assert opened.errors == [], "the page logged errors"
    finally:
        opened.page.close()
