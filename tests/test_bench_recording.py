"""The benchmark's recording robot fits both designs it measures (bench/realtime/recording.py).

``python -m bench.realtime`` runs this tree's ``serve`` and the baseline's
(59c482f) with the same ``recording`` module: this tree's serve takes the
recording robot through its hooks, the baseline's by a patch of its
``RobotSpec``; the recorder answers either design's driver calls.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import types
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[1] / "bench" / "realtime" / "recording.py"
_SPEC = importlib.util.spec_from_file_location("bench_realtime_recording", _PATH)
assert _SPEC is not None and _SPEC.loader is not None
recording = importlib.util.module_from_spec(_SPEC)
sys.modules[_SPEC.name] = recording  # its dataclasses look their module up
_SPEC.loader.exec_module(recording)  # stdlib only at import (the module says so)


class _Inner:
    def __init__(self) -> None:
        self.calls: list[str] = []

    def stop(self) -> None:
        self.calls.append("stop")

    def idle_all(self) -> None:
        self.calls.append("idle_all")


_ROOT = Path(__file__).resolve().parents[1]
# The harness's own start and stop of this tree's serve, as the benchmark runs it.
_SESSION = """
import json, sys, time
from pathlib import Path
from bench.realtime.harness import CANCEL, Line, new_design, start_server, stop_server
server = start_server(new_design(), Path(sys.argv[1]), ["--realtime", "off"])
try:
    client = Line(server.port)
    replies = [client.ask("C!W!0,L,H,20,1")]
    time.sleep(0.3)  # 20 half-steps at 1 ms
    replies += [client.ask(CANCEL), client.ask("I!!")]
    client.close()
finally:
    record = stop_server(server)
assert record is not None, "no record: " + "\\n".join(server.log[-20:])
print(json.dumps({"replies": replies, "positions": record.positions,
                  "steps": len(record.due), "marks": len(record.marks)}))
"""


def test_this_tree_s_serve_records_through_its_hooks_not_a_patch(tmp_path: Path) -> None:
    from halfstep.cli import serve

    assert not hasattr(serve, "RobotSpec")  # baseline_patch would refuse this tree
    done = subprocess.run(
        [sys.executable, "-c", _SESSION, str(tmp_path)],
        cwd=_ROOT,
        env={**os.environ, "PYTHONPATH": str(_ROOT)},
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    seen = json.loads(done.stdout.splitlines()[-1])
    assert seen["replies"][:2] == ["OK", "OK"]
    counter = int(seen["replies"][2].split()[1].split(":")[1])  # "OK 0:N 1:.."
    # The recording robot (Hooks.robot) made the steps the engine counted...
    assert seen["steps"] == 20 == abs(counter)
    assert seen["positions"] == [counter, 0, 0, 0, 0, 0]
    # ...and the cancel line was noted as the TCP server handed it in (Hooks.entered).
    assert seen["marks"] == 1


class _BaselineProcess:
    """The baseline's ``StepProcess``, as far as the patch touches it."""

    def submit(self, line: object) -> str:
        return f"one {line!r}"

    def submit_many(self, lines: list[object]) -> str:
        return f"{len(lines)} lines"


def test_the_baseline_gets_the_recording_robot_and_its_cancel_lines_noted() -> None:
    serve = types.SimpleNamespace(RobotSpec=object)
    marks: list[int] = []
    recording.baseline_patch(serve, _BaselineProcess, marks)
    assert serve.RobotSpec is recording.RecordingRecipe
    process = _BaselineProcess()
    assert process.submit("I!!") == "one 'I!!'"  # still the baseline's own call
    assert marks == []
    assert process.submit(recording.CANCEL_LINE) == f"one {recording.CANCEL_LINE!r}"
    assert process.submit_many([b"I!!", recording.CANCEL_LINE.encode()]) == "2 lines"
    assert len(marks) == 2 and marks == sorted(marks)


def test_a_serve_with_neither_hooks_nor_robot_spec_is_an_error_not_a_silent_real_robot() -> None:
    with pytest.raises(RuntimeError, match="neither Hooks nor"):
        recording.baseline_patch(types.SimpleNamespace(), _BaselineProcess, [])


@pytest.mark.parametrize("call", ["idle_all", "stop"])
def test_the_recorder_answers_either_design_s_halt(call: str) -> None:
    inner = _Inner()
    recorder = recording.Recorder(inner, "unused", lambda: 0)
    getattr(recorder, call)()
    assert inner.calls == [call]
    assert recorder.idle_all_calls == 1
