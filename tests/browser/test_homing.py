"""Homing and soft limits in the panel, in a real browser against a real
``halfstep serve`` on ``sim`` with a switch (docs/web.md): the Home buttons,
each motor's limits, and the jog greyed out at a limit."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from playwright.sync_api import BrowserContext, expect

from rigs.serve_process import LoggedServe

from .conftest import Panel, open_panel

# Motor 1: its switch 300 half-steps below the start, max 100 above it;
# 0.2 ms a half-step, so the homing takes a fraction of a second. Motor 2:
# its switch far away (a seek that goes on until it is stopped).
CONFIG = (
    '[motor.1]\ninterval = 0.0002\nendstop = -300\nhome = "L"\nmax = 100\nmin = -50\n'
    "home_travel = 1000\n"
    '[motor.2]\nmin = -10\nmax = 10\nendstop = -10000000\nhome = "L"\nhome_travel = 100000000\n'
)


@pytest.fixture(scope="module")
def serve(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LoggedServe]:
    folder = tmp_path_factory.mktemp("serve")
    config = folder / "arm.toml"
    config.write_text(CONFIG, encoding="utf-8")
    server = LoggedServe(folder / "serve.log", "--http-port", "0", "--config", str(config))
    try:
        yield server
    finally:
        assert server.stop() == 0, server.log


@pytest.fixture
def panel(browser: BrowserContext, serve: LoggedServe) -> Iterator[Panel]:
    assert serve.ask("C!W!A,N,S,0,1", "C!!") == ["OK", "OK"]
    opened = open_panel(browser, serve)
    try:
        yield opened
        assert opened.errors == [], "the page logged errors"
    finally:
        opened.page.close()


def last_reply(panel: Panel, command: str) -> str:
    entry = panel.page.locator("#log .entry", has_text=command).last
    # The panel shows "…" until the reply comes (panel.js): wait for the reply itself.
    expect(entry.locator(".reply")).not_to_have_text("…")
    return entry.locator(".reply").inner_text()


def test_home_buttons_only_for_motors_with_a_switch_and_the_limits_shown(panel: Panel) -> None:
    page = panel.page
    expect(page.locator("#home-all")).to_be_visible()
    expect(panel.row(1).locator(".home-btn")).to_be_visible()
    for motor in (0, 3, 4, 5):
        expect(panel.row(motor).locator(".home-btn")).to_be_hidden()
    expect(panel.row(1).locator(".limits")).to_have_text("-50 … 100")
    expect(panel.row(2).locator(".limits")).to_have_text("-10 … 10")
    expect(panel.row(0).locator(".limits")).to_have_text("\u2013")  # none


def test_home_on_the_switch_then_the_jog_at_the_limit_is_greyed_out(panel: Panel) -> None:
    page = panel.page
    row = panel.row(1)
    row.locator(".home-btn").click()
    expect(row.locator(".homed")).to_be_visible(timeout=20_000)
    assert last_reply(panel, "HOME 1") == "OK"
    expect(row.locator(".position")).to_have_text("0 (0.0°)")
    expect(row.locator(".limits")).to_have_class("limits holding")
    up = row.locator('.jog-btn[data-dir="R"]')
    down = row.locator('.jog-btn[data-dir="L"]')
    expect(up).to_be_enabled()
    # Up to the max: the R jog and nudge grey out, L stays.
    assert panel.serve.ask("C!W!1,R,U,0,1") == ["OK"]
    expect(row.locator(".position")).to_contain_text("100")
    expect(up).to_be_disabled()
    expect(row.locator('.nudge-btn[data-dir="R"]')).to_be_disabled()
    expect(down).to_be_enabled()
    down.hover()
    page.mouse.down()
    expect(up).to_be_enabled()  # off the limit again
    page.mouse.up()


def test_stop_all_cancels_a_home(panel: Panel) -> None:
    page = panel.page
    assert panel.serve.ask("HOME HERE 2") == ["OK"]
    panel.row(2).locator(".home-btn").click()
    expect(panel.row(2)).to_have_class("running")
    expect(page.locator("#home-all")).to_be_disabled()
    expect(panel.row(2).locator(".homed")).to_be_hidden()  # not homed while it homes
    assert panel.serve.ask("C!W!0,R,H,5,1") == [
        "ERR homing in progress; a stop (C!W!A,N,H,0,1) cancels it"
    ]
    page.click("#stop-all")
    assert last_reply(panel, "HOME 2") == "ERR motor 2: homing cancelled by a stop"
    expect(panel.row(2)).not_to_have_class("running")
    expect(page.locator("#home-all")).to_be_enabled()
