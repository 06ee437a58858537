"""The line protocol over WebSocket, end to end (src/halfstep/web/ws.py).

Exact about which replies come and in which order; time bounds are seconds.
"""

from __future__ import annotations

import asyncio
import json
import logging
import re
from typing import Any

import aiohttp
import pytest
from aiohttp import WSCloseCode, WSMsgType
from aiohttp.test_utils import TestClient

from halfstep.config import HttpSettings, ServerSettings
from halfstep.engine.session import Session
from halfstep.errors import ProtocolError
from halfstep.protocol.model import Motor
from halfstep.protocol.parser import MAX_LINE_BYTES, parse
from halfstep.realtime import StepClock
from halfstep.web.ws import MAX_MESSAGE_BYTES

from .conftest import TIMEOUT_S, receive_text, replies, run, web_client

ZEROS = "OK 0:0 1:0 2:0 3:0 4:0 5:0"
COUNTERS = re.compile(r"OK 0:-?\d+ 1:-?\d+ 2:-?\d+ 3:-?\d+ 4:-?\d+ 5:-?\d+")
OVERLONG = f"ERR line is longer than {MAX_LINE_BYTES} bytes; it was discarded up to its newline"


def own_origin(client: TestClient[Any, Any]) -> str:
    return f"http://127.0.0.1:{client.port}"


def running(step_clock: StepClock, motor: int) -> bool:
    def look(session: Session, now_ns: int) -> bool:
        return session.engine.plan()[Motor(motor)] is not None

    return step_clock.call(look)


async def eventually(condition: Any, timeout: float = 5.0) -> None:
    deadline = asyncio.get_running_loop().time() + timeout
    while not condition():
        assert asyncio.get_running_loop().time() < deadline, "timed out"
        await asyncio.sleep(0.01)


def test_replies_come_one_per_command_in_order(step_clock: StepClock) -> None:
    # Period 1000: one half-step a second, so none falls between C!! and I!!
    # even on a loaded machine (the counters after C!! must read 0).
    commands = ["C!W!0,R,H,20,1000", "I!!", "C!W!0,L,T,40,1", "C!!", "I!!", "R!!", "5,R,D,10,1"]

    async def test() -> None:
        async with web_client(step_clock) as client, client.ws_connect("/ws?status=0") as ws:
            for command in commands:  # pipelined: nothing awaited in between
                await ws.send_str(command)
            got = [await receive_text(ws) for _ in commands]
            assert got[0] == "OK"
            assert COUNTERS.fullmatch(got[1])
            assert got[2] == "ERR column 9: unit must be one of H, D, S, U, got 'T'"
            assert got[3:6] == ["OK", ZEROS, "OK"]
            assert got[6].startswith("ERR column 5: unit D needs a degree scale")

    run(test)


def test_bad_input_gets_err_and_the_socket_stays_open(step_clock: StepClock) -> None:
    async def test() -> None:
        async with web_client(step_clock) as client, client.ws_connect("/ws?status=0") as ws:
            for message in ["", "c!!", "I!! ", "I!!\nI!!", "\u00e9", "{}"]:
                await ws.send_str(message)
                reply = await receive_text(ws)
                assert reply.startswith("ERR "), (message, reply)
            await ws.send_str("")
            assert await receive_text(ws) == "ERR empty message: send one command per message"
            # One trailing newline (or CRLF) is allowed, as on TCP; binary frames work too.
            await ws.send_str("I!!\n")
            await ws.send_str("I!!\r\n")
            await ws.send_bytes(b"I!!")
            assert [await receive_text(ws) for _ in range(3)] == [ZEROS] * 3
            assert not ws.closed

    run(test)


def test_an_over_long_message_gets_one_err_and_a_huge_one_closes(step_clock: StepClock) -> None:
    async def test() -> None:
        async with web_client(step_clock) as client, client.ws_connect("/ws?status=0") as ws:
            await ws.send_str("I!!" + "!" * (MAX_LINE_BYTES - 3))  # exactly the limit
            assert (await receive_text(ws)).startswith("ERR ")
            await ws.send_str("I" * (MAX_LINE_BYTES + 1))
            assert await receive_text(ws) == OVERLONG
            await ws.send_str("I!!")
            assert await receive_text(ws) == ZEROS
            await ws.send_str("I" * MAX_MESSAGE_BYTES)  # 64 KiB exactly: still read
            assert await receive_text(ws) == OVERLONG
            await ws.send_str("I" * (MAX_MESSAGE_BYTES + 1))
            message = await ws.receive(10)
            assert message.type is WSMsgType.CLOSE
            assert ws.close_code == WSCloseCode.MESSAGE_TOO_BIG

    run(test)


def test_a_reply_of_126_bytes_or_more_comes_whole(step_clock: StepClock) -> None:
    # 126 and up: the frame's length takes two more bytes (RFC 6455, 5.2).
    line = "C!W!0,L,H,1,1." + "0" * 100 + "|1,L,H," + "9" * 30 + ",1"  # an error at column 122
    with pytest.raises(ProtocolError) as caught:
        parse(line)
    expected = f"ERR {caught.value}"
    assert len(expected) >= 126

    async def test() -> None:
        async with web_client(step_clock) as client, client.ws_connect("/ws?status=0") as ws:
            for message in [line, "I!!", line]:
                await ws.send_str(message)
            assert [await receive_text(ws) for _ in range(3)] == [expected, ZEROS, expected]

    run(test)


def test_invalid_utf8_in_a_text_frame_closes_with_1007(step_clock: StepClock) -> None:
    async def test() -> None:
        async with web_client(step_clock) as client, client.ws_connect("/ws?status=0") as ws:
            await ws.send_bytes(b"I!!\xff")  # raw bytes go in binary frames: an ERR
            assert (await receive_text(ws)).startswith("ERR column 4: ")
            await ws.send_frame(b"I!!\xff", WSMsgType.TEXT)
            message = await ws.receive(10)
            assert message.type is WSMsgType.CLOSE
            assert message.data == WSCloseCode.INVALID_TEXT

    run(test)


def test_status_messages_stream_while_moving_and_only_on_change_when_idle(
    step_clock: StepClock,
) -> None:
    async def test() -> None:
        async with web_client(step_clock) as client, client.ws_connect("/ws") as ws:
            first = json.loads(await receive_text(ws))
            assert first["type"] == "status"
            assert first["idle"] is True and first["moving"] is False
            assert first["current"] is None and first["queue_length"] == 0
            assert first["fault"] is None
            assert [m["name"] for m in first["motors"]] == [
                "base",
                "shoulder",
                "elbow",
                "wrist",
                "hand",
                "plier",
            ]
            assert first["motors"][0] == {
                "motor": 0,
                "name": "base",
                "counter": 0,
                "degrees": 0.0,
                "halfsteps_per_degree": pytest.approx(4096 / 360),
                "running": False,
                "position": 0,
                "position_degrees": 0.0,
                "homed": False,
                "uncertain": False,
                "bound": 0,
                "min": None,
                "max": None,
                "limits_hold": False,
                "switch": False,
            }
            assert first["homing"] is False
            assert first["motors"][5]["degrees"] is None
            assert first["motors"][5]["halfsteps_per_degree"] is None

            await ws.send_str("C!W!0,R,U,0,1|1,L,H,1000000,2")
            statuses: list[dict[str, Any]] = []
            while len(statuses) < 25:
                text = await receive_text(ws)
                if text.startswith("{"):
                    status = json.loads(text)
                    if status["moving"]:
                        statuses.append(status)
                else:
                    assert text == "OK"
            last = statuses[-1]
            assert last["motors"][0]["counter"] > 0 and last["motors"][0]["running"]
            assert last["motors"][1]["counter"] < 0
            assert last["motors"][0]["degrees"] == round(
                last["motors"][0]["counter"] * 360 / 4096, 3
            )
            assert last["current"]["wait_mode"] == "W"
            assert last["current"]["instructions"] == [
                {"motor": 0, "text": "0,R,U,0,1", "state": "running"},
                {"motor": 1, "text": "1,L,H,1000000,2", "state": "running"},
            ]
            # At least 20 a second while moving, by the server's own clock.
            seqs = [s["seq"] for s in statuses]
            assert seqs == sorted(seqs)
            span_s = (statuses[-1]["t_ns"] - statuses[0]["t_ns"]) / 1e9
            assert (len(statuses) - 1) / span_s >= 20, span_s

            await ws.send_str("C!W!A,N,U,0,1")
            while True:  # up to the reply, then statuses until nothing moves
                text = await receive_text(ws)
                if text.startswith("{") and not json.loads(text)["moving"]:
                    break
            stopped = json.loads(text)
            assert stopped["idle"] is False  # an endless stop is still a set
            with pytest.raises(asyncio.TimeoutError):
                text = await receive_text(ws, timeout=0.5)
                pytest.fail(f"a status while nothing changed: {text}")
            # A change made elsewhere (here, straight on the step thread) shows.
            step_clock.submit("C!!")
            changed = json.loads(await receive_text(ws, timeout=2))
            assert [m["counter"] for m in changed["motors"]] == [0] * 6
            assert changed["seq"] > stopped["seq"]

    run(test)


def test_status_shows_the_chain(step_clock: StepClock) -> None:
    async def test() -> None:
        async with web_client(step_clock) as client, client.ws_connect("/ws") as ws:
            for command in ["C!N!0,R,H,100000,1|5,N,S,100,1", "A!W!1,L,S,5.2,3", "A!N!2,R,D,40,1"]:
                await ws.send_str(command)
            assert await replies(ws, 3) == ["OK"] * 3
            while True:
                status = json.loads(await receive_text(ws))
                if status["queue_length"] == 2:
                    break
            assert status["current"]["wait_mode"] == "N"
            assert [i["text"] for i in status["current"]["instructions"]] == [
                "0,R,H,100000,1",
                "5,N,S,100,1",
            ]
            index = status["current"]["index"]
            assert status["queued"] == [
                {"index": index + 1, "wait_mode": "W", "text": "1,L,S,5.2,3"},
                {"index": index + 2, "wait_mode": "N", "text": "2,R,D,40,1"},
            ]
            # An instruction that ended stays in the set, marked so.
            await ws.send_str("M!W!0,R,H,1,1")
            assert await replies(ws, 1) == ["OK"]
            while True:
                status = json.loads(await receive_text(ws))
                states = {i["motor"]: i["state"] for i in status["current"]["instructions"]}
                if states[0] == "ended":
                    break
            assert states == {0: "ended", 5: "running"}

    run(test)


def test_a_client_may_opt_out_of_status(step_clock: StepClock) -> None:
    async def test() -> None:
        async with web_client(step_clock) as client, client.ws_connect("/ws?status=0") as ws:
            await ws.send_str("C!W!0,R,U,0,1")
            assert await receive_text(ws) == "OK"
            with pytest.raises(asyncio.TimeoutError):
                await ws.receive(0.4)
            await ws.send_str("I!!")
            assert COUNTERS.fullmatch(await receive_text(ws))
            response = await client.get("/ws?status=yes")
            assert response.status == 400

    run(test)


@pytest.mark.parametrize(
    ("origin", "host", "status"),
    [
        ("own", None, 101),
        (None, None, 101),  # no browser: as open as the TCP port
        ("http://evil.example", None, 403),
        ("null", None, 403),
        ("https://own", None, 403),  # another scheme is another origin
        ("http://arm.lab:8080", None, 101),  # configured
        ("HTTP://ARM.LAB:8080", None, 101),
        ("http://evil.example:{port}", "evil.example:{port}", 421),  # DNS rebinding
        ("http://localhost:{port}", "localhost:{port}", 101),
        ("http://localhost:{port}", "127.0.0.1:{port}", 101),  # another of its names
    ],
    ids=[
        "own",
        "none",
        "other",
        "null",
        "scheme",
        "configured",
        "case",
        "rebind",
        "localhost",
        "other-name",
    ],
)
def test_only_allowed_origins_may_open_the_socket(
    step_clock: StepClock,
    caplog: pytest.LogCaptureFixture,
    origin: str | None,
    host: str | None,
    status: int,
) -> None:
    http = HttpSettings(origins=("http://arm.lab:8080",))

    async def test() -> None:
        async with web_client(step_clock, http) as client:
            own = own_origin(client)
            wanted = origin
            if wanted is not None:
                wanted = wanted.replace("https://own", "https" + own[4:]).replace("own", own)
                wanted = wanted.replace("{port}", str(client.port))
            headers = {} if wanted is None else {"Origin": wanted}
            if host is not None:
                headers["Host"] = host.replace("{port}", str(client.port))
            if status == 101:
                async with client.ws_connect("/ws?status=0", headers=headers) as ws:
                    await ws.send_str("I!!")
                    assert await receive_text(ws) == ZEROS
            else:
                with (
                    caplog.at_level(logging.WARNING, "halfstep.web"),
                    pytest.raises(aiohttp.WSServerHandshakeError) as refused,
                ):
                    await client.ws_connect("/ws", headers=headers)
                assert refused.value.status == status
                assert any("refused" in r.getMessage() for r in caplog.records)

    run(test)


def test_past_max_clients_a_socket_is_refused(step_clock: StepClock) -> None:
    async def test() -> None:
        async with web_client(step_clock, server=ServerSettings(max_clients=1)) as client:
            async with client.ws_connect("/ws?status=0") as ws:
                with pytest.raises(aiohttp.WSServerHandshakeError) as refused:
                    await client.ws_connect("/ws")
                assert refused.value.status == 503
                await ws.send_str("I!!")
                assert await receive_text(ws) == ZEROS
            async with client.ws_connect("/ws?status=0") as again:
                await again.send_str("I!!")
                assert await receive_text(again) == ZEROS

    run(test)


def test_the_dead_mans_switch_stops_what_a_lost_socket_left_turning(step_clock: StepClock) -> None:
    async def test() -> None:
        async with web_client(step_clock) as client:
            async with client.ws_connect("/ws?status=0&deadman=1") as ws:
                await ws.send_str("M!D!0,R,U,0,1")
                await ws.send_str("M!D!1,L,U,0,1")
                await ws.send_str("M!D!1,N,U,0,1")  # released by the client itself
                await ws.send_str("M!D!2,R,U,0,1")
                assert await replies(ws, 4) == ["OK"] * 4
                assert (
                    running(step_clock, 0) and not running(step_clock, 1) and running(step_clock, 2)
                )
                step_clock.submit("M!D!2,L,U,0,1")  # someone else took motor 2 over
            await eventually(lambda: not running(step_clock, 0))
            assert running(step_clock, 2), "another client's instruction is not ours to stop"
            # Without the switch, a socket's motion outlives it, as on TCP.
            async with client.ws_connect("/ws?status=0") as ws:
                await ws.send_str("M!D!3,R,U,0,1")
                assert await replies(ws, 1) == ["OK"]
            await asyncio.sleep(0.2)
            assert running(step_clock, 3)

    run(test)


def test_messages_sent_right_before_a_close_are_still_carried_out(step_clock: StepClock) -> None:
    # The scheduler answers what a socket read in rounds of its own; a close
    # read meanwhile must not lose the messages read before it.
    async def test() -> None:
        async with web_client(step_clock) as client:
            async with client.ws_connect("/ws?status=0") as ws:
                for _ in range(100):
                    await ws.send_str("I!!")
                await ws.send_str("M!D!4,R,U,0,1")
            await eventually(lambda: running(step_clock, 4))

    run(test)


def test_busy_sockets_and_a_lone_one_each_get_every_reply_in_order(
    step_clock: StepClock,
) -> None:
    async def test() -> None:
        async with web_client(step_clock) as client:
            busy = [await client.ws_connect("/ws?status=0") for _ in range(5)]
            try:
                for ws in busy:
                    for k in range(300):
                        await ws.send_str("I!!" if k % 2 else f"X{k}")
                async with client.ws_connect("/ws?status=0") as lone:
                    for k in range(5):
                        await lone.send_str(f"X{k}")
                        assert await replies(lone, 1) == [
                            f"ERR column 1: motor must be one of 0, 1, 2, 3, 4, 5, A, got 'X{k}'"
                        ]
                for ws in busy:
                    got = await replies(ws, 300)
                    assert got[1::2] == [ZEROS] * 150
                    assert [r.rsplit(" ", 1)[-1] for r in got[::2]] == [
                        f"'X{k}'" for k in range(0, 300, 2)
                    ]
            finally:
                for ws in busy:
                    await ws.close()

    run(test)


def test_many_clients_each_get_their_own_replies(step_clock: StepClock) -> None:
    async def test() -> None:
        async with web_client(step_clock) as client:
            sockets = [await client.ws_connect(f"/ws?status={k % 2}") for k in range(8)]
            try:
                for k, ws in enumerate(sockets):
                    await ws.send_str("I!!" if k % 3 else "I!")
                for k, ws in enumerate(sockets):
                    reply = (await replies(ws, 1))[0]
                    assert reply.startswith("OK 0:") if k % 3 else reply.startswith("ERR ")
            finally:
                for ws in sockets:
                    await ws.close()

    run(test)


def test_the_server_closes_its_sockets_on_shutdown(step_clock: StepClock) -> None:
    async def test() -> None:
        async with web_client(step_clock) as client:
            ws = await client.ws_connect("/ws")
            await receive_text(ws)  # the first status
            await client.server.close()
            message = await ws.receive(10)
            assert message.type is WSMsgType.CLOSE
            assert (message.data, message.extra) == (WSCloseCode.GOING_AWAY, "server shutting down")
            await ws.close()

    run(test)


def test_a_failing_sample_is_logged_and_the_stream_goes_on(
    step_clock: StepClock, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    from halfstep.web import stream

    calls = []
    real = stream.take_sample

    def flaky(session: Session, now_ns: int) -> stream.Sample:
        calls.append(now_ns)
        if len(calls) == 1:
            raise RuntimeError("a bug")
        return real(session, now_ns)

    monkeypatch.setattr(stream, "take_sample", flaky)

    async def test() -> None:
        async with web_client(step_clock) as client, client.ws_connect("/ws") as ws:
            status = json.loads(await receive_text(ws))
            assert status["type"] == "status"

    with caplog.at_level(logging.CRITICAL, "halfstep.web.stream"):
        run(test)
    assert "status stream: sampling failed" in caplog.text


def test_a_dead_step_clock_is_said_once_and_every_socket_closes_with_1011(
    step_clock: StepClock, caplog: pytest.LogCaptureFixture
) -> None:
    async def test() -> None:
        async with web_client(step_clock) as client:
            async with client.ws_connect("/ws") as ws:
                await ws.send_str("C!W!0,R,U,0,1")
                while True:  # until the status shows the motor running
                    text = await receive_text(ws)
                    if text.startswith("{") and json.loads(text)["moving"]:
                        break
                step_clock.on_dead("it was killed")
                while True:
                    status = json.loads(await receive_text(ws))
                    if status.get("step_clock") == "stopped":
                        break
                assert status["moving"] is False
                assert not any(m["running"] for m in status["motors"])
                assert status["fault"] == (
                    "the step clock stopped (it was killed); every motor is stopped; "
                    "restart the server"
                )
                closing = await ws.receive(TIMEOUT_S)
                assert closing.type is WSMsgType.CLOSE
                assert closing.data == 1011
                assert closing.extra == "the step clock stopped; restart the server"
            # A panel that reconnects is told the same, and closed again.
            async with client.ws_connect("/ws") as again:
                status = json.loads(await receive_text(again))
                assert status["step_clock"] == "stopped"
                assert (await again.receive(TIMEOUT_S)).data == 1011

    with caplog.at_level(logging.CRITICAL, "halfstep.web.stream"):
        run(test)
    assert "sampling failed" not in caplog.text
