"""The benchmark's recording robot fits both designs it measures (bench/realtime/recording.py).

``python -m bench.realtime`` runs this tree's ``serve`` and the baseline's
(59c482f) with the same ``recording`` module: it must replace the robot recipe
under either name, and answer either design's driver calls.
"""

from __future__ import annotations

import importlib.util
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


@pytest.mark.parametrize("name", ["RobotRecipe", "RobotSpec"])
def test_the_recipe_is_replaced_under_either_design_s_name(name: str) -> None:
    serve = types.SimpleNamespace(**{name: object})
    recording.replace_recipe(serve)
    assert getattr(serve, name) is recording.RecordingRecipe
    assert not hasattr(serve, {"RobotRecipe": "RobotSpec", "RobotSpec": "RobotRecipe"}[name])


def test_a_serve_with_neither_name_is_an_error_not_a_silent_real_robot() -> None:
    with pytest.raises(RuntimeError, match="RobotRecipe"):
        recording.replace_recipe(types.SimpleNamespace())


@pytest.mark.parametrize("call", ["idle_all", "stop"])
def test_the_recorder_answers_either_design_s_halt(call: str) -> None:
    inner = _Inner()
    recorder = recording.Recorder(inner, "unused", lambda: 0)
    getattr(recorder, call)()
    assert inner.calls == [call]
    assert recorder.idle_all_calls == 1
