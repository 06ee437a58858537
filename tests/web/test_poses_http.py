"""``/poses``: the panel's poses over HTTP, on the real app and a real step thread."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from aiohttp.test_utils import TestClient, TestServer

from halfstep.config import HttpSettings, ServerSettings
from halfstep.poses import PoseFile
from halfstep.protocol.arm import DEFAULT_ARM
from halfstep.realtime import StepClock
from halfstep.web import make_app

from .conftest import run, started


def _client(step_clock: StepClock, path: Path) -> TestClient[Any, Any]:
    app = make_app(step_clock, DEFAULT_ARM, HttpSettings(), ServerSettings(), PoseFile(path))
    return TestClient(TestServer(app, host="127.0.0.1"))


def test_save_list_move_delete(step_clock: StepClock, tmp_path: Path) -> None:
    path = tmp_path / "poses.toml"

    async def test() -> None:
        async with _client(started(step_clock), path) as client:
            listed = await client.get("/poses")
            assert await listed.json() == {"file": str(path), "poses": []}
            saved = await client.put("/poses/reach", json={"counters": [-40, 20, 0, 0, 0, 0]})
            assert saved.status == 200
            assert await saved.json() == {"name": "reach", "counters": [-40, 20, 0, 0, 0, 0]}
            listed = await client.get("/poses")
            assert (await listed.json())["poses"] == [
                {"name": "reach", "counters": [-40, 20, 0, 0, 0, 0]}
            ]
            moved = await client.get("/poses/reach/move", params={"from": "0,0,0,0,0,0"})
            assert await moved.json() == {"name": "reach", "command": "C!W!0,L,H,40,1|1,R,H,20,2"}
            full = await client.get(
                "/poses/reach/move", params={"from": "0,0,0,0,0,0", "speed": "full"}
            )
            assert (await full.json())["command"] == "C!W!0,L,H,40,1|1,R,H,20,1"
            there = await client.get("/poses/reach/move", params={"from": "-40,20,0,0,0,0"})
            assert (await there.json())["command"] is None
            deleted = await client.delete("/poses/reach")
            assert deleted.status == 200
            again = await client.delete("/poses/reach")
            assert again.status == 404
            assert await again.json() == {"error": "no pose 'reach'"}
        assert PoseFile(path).load() == {}

    run(test)


def test_bad_requests_change_nothing(step_clock: StepClock, tmp_path: Path) -> None:
    path = tmp_path / "poses.toml"

    async def test() -> None:
        async with _client(started(step_clock), path) as client:
            for name, body, message in [
                ("a.b", {"counters": [0] * 6}, "a pose name is 1 to 40 letters"),
                ("ok", {"counters": [0] * 5}, "a pose is 6 integer counters"),
                ("ok", {"counters": [0, 0, 0, 0, 0, "1"]}, "a pose is 6 integer counters"),
                ("ok", [1, 2], "a pose is 6 integer counters"),
            ]:
                reply = await client.put(f"/poses/{name}", json=body)
                assert reply.status == 400
                assert message in (await reply.json())["error"]
            reply = await client.put("/poses/ok", data=b"{not json")
            assert reply.status == 400
            reply = await client.get("/poses/none/move", params={"from": "0,0,0,0,0,0"})
            assert reply.status == 404
            reply = await client.get("/poses/none/move", params={"from": "0,0"})
            assert reply.status == 400
            reply = await client.get("/poses/x/move", params={"from": "0,0,0,0,0,0", "speed": "x"})
            assert reply.status == 400
        assert not path.exists()

    run(test)


def test_another_sites_page_cannot_change_poses(step_clock: StepClock, tmp_path: Path) -> None:
    path = tmp_path / "poses.toml"

    async def test() -> None:
        async with _client(started(step_clock), path) as client:
            evil = {"Origin": "http://evil.example"}
            reply = await client.put("/poses/x", json={"counters": [0] * 6}, headers=evil)
            assert reply.status == 403
            assert "forbidden: origin 'http://evil.example'" in (await reply.json())["error"]
            reply = await client.delete("/poses/x", headers=evil)
            assert reply.status == 403
        assert not path.exists()

    run(test)


def test_a_broken_file_is_a_500_with_its_reason(step_clock: StepClock, tmp_path: Path) -> None:
    path = tmp_path / "poses.toml"
    path.write_text("[poses\n")

    async def test() -> None:
        async with _client(started(step_clock), path) as client:
            reply = await client.get("/poses")
            assert reply.status == 500
            assert "not valid TOML" in (await reply.json())["error"]

    run(test)
