"""``halfstep simulate --config`` with ``accel`` (decisions.md 8): the issue's
Done-when through the command line, checked against section 8's formula."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from halfstep.cli.main import main


def _simulate(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], config: str, lines: list[str]
) -> list[str]:
    arm = tmp_path / "arm.toml"
    arm.write_text(config, encoding="utf-8")
    script = tmp_path / "moves.script"
    script.write_text("".join(f"{line}\n" for line in lines), encoding="utf-8")
    assert main(["simulate", "--config", str(arm), str(script)]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    return out.splitlines()


def _base(reply: str) -> int:
    return int(reply.split()[2].split(":")[1])  # "t OK 0:n 1:..."


def _ramped_ns(k: int) -> int:
    """Step k of ``0,R,H,2000,1`` from rest at 0 with A = 2000 (up, cruise, down)."""
    if k <= 250:
        return math.isqrt(2 * k * 10**18 // 2000)
    if k <= 1750:
        return 500_000_000 + (k - 250) * 1_000_000
    left = (2000 - k) * 10**15
    root = math.isqrt(left)
    return 2_500_000_000 - (root if root * root == left else root + 1)


def test_the_done_when_through_simulate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # Whole microseconds (the script's resolution), in every phase.
    instants = [0, 31_622, 31_623, 250_000, 499_999, 500_000, 1_234_567, 2_000_000]
    instants += [2_100_001, 2_499_999, 2_500_000, 3_000_000]
    lines = ["0 C!W!0,R,H,2000,1"] + [f"{us // 10**6}.{us % 10**6:06d} I!!" for us in instants]
    out = _simulate(tmp_path, capsys, "[motor.0]\naccel = 2000\n", lines)
    assert out[0] == "0.000000 OK"
    for us, reply in zip(instants, out[1:], strict=True):
        due = sum(1 for k in range(1, 2001) if _ramped_ns(k) <= us * 1000)
        assert _base(reply) == due, (us, reply)
    assert _base(out[instants.index(500_000) + 1]) == 250
    assert _base(out[-1]) == 2000


def test_stop_all_at_one_second_rests_on_1000_at_one_and_a_half(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    lines = ["0 C!W!0,R,H,2000,1", "1 C!W!A,N,H,0,1", "1.499999 I!!", "1.5 I!!", "9 I!!"]
    out = _simulate(tmp_path, capsys, "[motor.0]\naccel = 2000\n", lines)
    assert [_base(reply) for reply in out[2:]] == [999, 1000, 1000]


def test_without_accel_the_same_script_moves_at_its_rate_from_the_start(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    lines = ["0 C!W!0,R,H,2000,1", "0.5 I!!", "1 C!W!A,N,H,0,1", "1.5 I!!"]
    plain = _simulate(tmp_path, capsys, "[motor.0]\naccel = 0\n", lines)
    assert [_base(reply) for reply in (plain[1], plain[3])] == [500, 1000]
    ramped = _simulate(tmp_path, capsys, "[motor.0]\naccel = 2000\n", lines)
    assert [_base(reply) for reply in (ramped[1], ramped[3])] == [250, 1000]
