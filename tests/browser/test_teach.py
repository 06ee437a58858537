"""The panel's Teach card (teach.js): Record, Play and Poses, in Debian's Chromium.

A server of its own, with its poses in a scratch file. What must hold exactly
holds exactly: a recorded jog replays to the same counter (it is kept as the
half-steps it made), a pose is reached exactly; timings are generous.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright.sync_api import BrowserContext, expect

from halfstep.cli.simulate import read_script
from halfstep.poses import PoseFile
from rigs.serve_process import LoggedServe

from .conftest import ARTIFACTS, ROOT, Panel, open_panel
from .test_panel import log_entries, wait_until


def settled(panel: Panel, motor: int) -> int:
    """The motor's counter once the server says it has stopped, and the page agrees.

    Read from the server until it stays put for 0.3 s: on a busy machine a
    stop takes effect a little after the page has shown it (the step
    clock's lead).
    """
    value = panel.serve.counters()[motor]
    deadline = time.monotonic() + 15
    while True:
        time.sleep(0.3)
        now = panel.serve.counters()[motor]
        if now == value:
            break
        assert time.monotonic() < deadline, "the motor never stopped"
        value = now
    expect(panel.row(motor).locator(".counter")).to_have_text(str(value))
    return value


@pytest.fixture(scope="module")
def serve(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LoggedServe]:
    folder = tmp_path_factory.mktemp("teach")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("HALFSTEP_POSES", str(folder / "poses.toml"))
        server = LoggedServe(folder / "serve.log", "--http-port", "0")
    server.poses = folder / "poses.toml"  # type: ignore[attr-defined]
    try:
        yield server
    finally:
        assert server.stop() == 0, server.log


@pytest.fixture
def panel(browser: BrowserContext, serve: LoggedServe) -> Iterator[Panel]:
    assert serve.ask("C!W!A,N,H,0,1", "C!!") == ["OK", "OK"]
    opened = open_panel(browser, serve)
    expect(opened.page.locator("#teach")).to_be_visible()
    try:
        yield opened
        assert opened.errors == [], "the page logged errors"
    finally:
        opened.page.close()


def _reset(panel: Panel) -> None:
    assert panel.serve.ask("C!W!A,N,H,0,1", "C!!") == ["OK", "OK"]
    expect(panel.row(0).locator(".counter")).to_have_text("0")


def _play_file(panel: Panel, path: Path, lines: int) -> None:
    panel.page.set_input_files("#play-file", str(path))
    expect(panel.page.locator("#play-state")).to_contain_text(f"{lines} lines")
    panel.page.click("#play")


# Notes each text ``#script-line`` shows, in window.shownLines.
SHOWN_LINES = """() => {
  window.shownLines = [];
  const note = () => {
    const tag = document.getElementById('script-line');
    const text = tag ? tag.textContent : null;
    const seen = window.shownLines;
    if (text && seen[seen.length - 1] !== text) seen.push(text);
  };
  const all = {subtree: true, childList: true, characterData: true};
  new MutationObserver(note).observe(document.body, all);
}"""


def test_record_a_jog_and_a_nudge_then_play_it_back(panel: Panel, tmp_path: Path) -> None:
    page = panel.page
    page.click("#record")
    expect(page.locator("#record")).to_have_attribute("aria-pressed", "true")
    panel.row(0).locator('.jog-btn[data-dir="R"]').hover()
    page.mouse.down()
    wait_until(lambda: panel.counter(0) > 150)
    page.mouse.up()
    jogged = settled(panel, 0)
    panel.row(1).locator(".nudge-value").fill("150")
    panel.row(1).locator('.nudge-btn[data-dir="L"]').click()
    wait_until(lambda: panel.serve.counters()[1] == -150)
    page.click("#record")
    expect(page.locator("#record-state")).to_have_text("2 lines recorded")
    with page.expect_download() as caught:
        page.click("#record-download")
    download = caught.value
    assert download.suggested_filename == "halfstep-recording.script"
    path = tmp_path / "recorded.script"
    download.save_as(str(path))
    text = path.read_text()
    assert text.startswith("# recorded in the halfstep panel, ")
    script = read_script(text.splitlines(), "recorded")  # simulate's format
    assert [line.command for line in script] == [
        f"M!D!0,R,H,{jogged},1",  # the jog, as the half-steps it made
        "M!D!1,L,H,150,1",
    ]
    assert 0 <= script[0].t_ns < script[1].t_ns
    ended = tuple(panel.serve.counters())
    assert ended == (jogged, -150, 0, 0, 0, 0)

    _reset(panel)
    # The line being played shows only while its set runs (a few tenths of a
    # second): note every text it shows rather than race to see it.
    page.evaluate(SHOWN_LINES)
    _play_file(panel, path, 2)
    expect(page.locator("#play-state")).to_have_text("recorded.script: played", timeout=20_000)
    shown = page.evaluate("window.shownLines")
    assert any("recorded.script line 3: M!D!0,R,H," in text for text in shown), shown
    wait_until(lambda: tuple(panel.serve.counters()) == ended)
    assert settled(panel, 0) == jogged
    sent = [command for command, _ in log_entries(panel)]
    assert sent[-2:] == [f"M!D!0,R,H,{jogged},1", "M!D!1,L,H,150,1"]


def test_an_err_line_stops_the_play_and_every_motor(panel: Panel, tmp_path: Path) -> None:
    page = panel.page
    path = tmp_path / "bad.script"
    path.write_text("0 C!W!0,R,H,5000,1\n0.2 C!W!0,L,T,1,1\n0.4 C!W!1,R,H,10,1\n")
    _play_file(panel, path, 3)
    expect(page.locator("#play-state")).to_contain_text(
        "stopped: line 2 answered ERR column 9: unit must be one of H, D, S, U, got 'T'"
    )
    stopped = settled(panel, 0)
    assert 100 <= stopped <= 1000
    time.sleep(0.5)
    assert panel.serve.counters()[1] == 0  # line 3 was never sent
    expect(page.locator("#current")).to_contain_text("idle")  # the chain is empty
    expect(page.locator("#play")).to_be_enabled()


def test_keep_going_plays_past_an_err(panel: Panel, tmp_path: Path) -> None:
    page = panel.page
    path = tmp_path / "bad.script"
    path.write_text("0 C!W!0,L,T,1,1\n0.2 C!W!1,R,H,10,1\n")
    page.check("#play-keep-going")
    _play_file(panel, path, 2)
    expect(page.locator("#play-state")).to_have_text("bad.script: played, with ERR replies")
    wait_until(lambda: panel.serve.counters()[1] == 10)


def test_stop_all_stops_the_play(panel: Panel, tmp_path: Path) -> None:
    page = panel.page
    path = tmp_path / "long.script"
    # The second line is due 4 s in: on a loaded machine the first steps
    # may take a second or more to show, and STOP ALL must come before it.
    path.write_text("0 C!W!0,R,H,5000,1\n4 C!W!1,R,H,10,1\n")
    _play_file(panel, path, 2)
    started = time.monotonic()
    wait_until(lambda: panel.counter(0) > 20)
    page.click("#stop-all")
    expect(page.locator("#play-state")).to_have_text("stopped by STOP ALL")
    settled(panel, 0)
    time.sleep(max(0.0, started + 4.5 - time.monotonic()))
    assert panel.serve.counters()[1] == 0


def test_a_malformed_script_is_refused_with_its_line(panel: Panel, tmp_path: Path) -> None:
    path = tmp_path / "typo.script"
    path.write_text("0 I!!\n0.5 I!!\n0.2 I!!\n")
    panel.page.set_input_files("#play-file", str(path))
    expect(panel.page.locator("#play-state")).to_have_text(
        "typo.script: line 3: time 0.2 is earlier than the line before; times must not decrease"
    )
    panel.page.click("#play")
    expect(panel.page.locator("#play-state")).to_have_text("choose a script file first")


def test_save_a_pose_move_away_and_go_back(panel: Panel, serve: LoggedServe) -> None:
    page = panel.page
    assert serve.ask("C!W!0,L,H,40,1|1,R,H,20,1|5,R,H,30,1") == ["OK"]
    wait_until(lambda: tuple(serve.counters()) == (-40, 20, 0, 0, 0, 30))
    page.fill("#pose-name", "reach")
    page.click("#pose-save")
    item = page.locator('#pose-list li[data-pose="reach"]')
    expect(item).to_contain_text("0:-40 1:20 2:0 3:0 4:0 5:30")
    assert PoseFile(serve.poses).load()["reach"] == (-40, 20, 0, 0, 0, 30)  # type: ignore[attr-defined]
    expect(page.locator("#pose-file")).to_contain_text(str(serve.poses))  # type: ignore[attr-defined]

    assert serve.ask("C!W!0,R,H,100,1|2,L,H,30,1") == ["OK"]
    wait_until(lambda: tuple(serve.counters()) == (60, 20, -30, 0, 0, 30))
    item.locator('button[data-speed="together"]').click()
    wait_until(lambda: tuple(serve.counters()) == (-40, 20, 0, 0, 0, 30))
    assert ("C!W!0,L,H,100,1|2,R,H,30,3.333333", "OK") in log_entries(panel)

    assert serve.ask("C!W!3,R,H,25,1") == ["OK"]
    wait_until(lambda: serve.counters()[3] == 25)
    item.locator('button[data-speed="full"]').click()
    wait_until(lambda: tuple(serve.counters()) == (-40, 20, 0, 0, 0, 30))
    assert ("C!W!3,L,H,25,1", "OK") in log_entries(panel)
    item.locator('button[data-speed="full"]').click()
    expect(page.locator("#pose-state")).to_have_text("already at reach")

    item.locator('button[aria-label="delete pose reach"]').click()
    expect(item).to_have_count(0)
    assert "reach" not in PoseFile(serve.poses).load()  # type: ignore[attr-defined]


def test_teach_screenshot(panel: Panel, serve: LoggedServe, tmp_path: Path) -> None:
    """The Teach card at work, kept in test-artifacts/ (and for docs/teach.md)."""
    page = panel.page
    for name, counters in [("home", [0] * 6), ("pick", [-1024, 341, -512, 0, 0, 400])]:
        PoseFile(serve.poses).save(name, counters)  # type: ignore[attr-defined]
    page.reload()
    expect(page.locator("#conn")).to_have_attribute("data-state", "connected")
    expect(page.locator('#pose-list li[data-pose="pick"]')).to_be_visible()
    path = tmp_path / "pick-and-place.script"
    shutil.copyfile(ROOT / "examples" / "pick-and-place.script", path)
    _play_file(panel, path, 12)
    wait_until(lambda: serve.counters()[1] > 150)
    expect(page.locator("#script-line")).to_contain_text("pick-and-place.script line ")
    page.evaluate("window.scrollTo(0, 0)")  # the sticky header stays at the top of the picture
    ARTIFACTS.mkdir(exist_ok=True)
    shot = ARTIFACTS / "teach.png"
    page.screenshot(path=str(shot), full_page=True)
    assert shot.stat().st_size > 10_000
    if os.environ.get("HALFSTEP_DOCS_SCREENSHOT") == "1":
        shutil.copyfile(shot, ROOT / "docs" / "images" / "teach.png")
    page.click("#stop-all")
    expect(page.locator("#play-state")).to_have_text("stopped by STOP ALL")


@pytest.mark.parametrize("width", [360, 390, 768])
def test_the_pose_list_fits_a_phone(
    browser: BrowserContext, serve: LoggedServe, width: int
) -> None:
    """Saved poses, a long name among them: each row wraps inside the card, no
    sideways scroll, every button clickable (the checks of test_layout.py)."""
    from .test_layout import check

    poses = PoseFile(serve.poses)  # type: ignore[attr-defined]
    saved = [("home", [0] * 6), ("pick-from-the-left-tray", [-1024, 341, -512, 0, 0, 400])]
    for name, counters in saved:
        poses.save(name, counters)
    page = browser.new_page()
    page.set_viewport_size({"width": width, "height": 740})
    try:
        page.goto(serve.url)
        expect(page.locator("#conn")).to_have_attribute("data-state", "connected")
        expect(page.locator('#pose-list li[data-pose="pick-from-the-left-tray"]')).to_be_visible()
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / f"teach-poses-{width}.png"), full_page=True)
        assert check(page, "checkLayout") == []
        assert check(page, "checkClickable") == []
    finally:
        page.close()
        for name, _ in saved:
            poses.delete(name)
