"""``halfstep check`` at the edges of line framing (decisions.md, section 1).

Where the 4096-byte limit falls (bytes before the dropped ``\r``, bytes not
characters), and the column of a bad byte or of a line's first fault. Each
expected verdict was worked out by hand from the rules. The timing and chain
rules at their edges are pinned by ``tests/golden/audit-*``.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from halfstep.cli.main import main

NOT_ALLOWED = "is not allowed: commands are printable ASCII only"
OVERLONG = "ERR line is longer than 4096 bytes; it was discarded up to its newline"


def _check(capsys: pytest.CaptureFixture[str], tmp_path: Path, data: bytes) -> list[str]:
    path = tmp_path / "commands.txt"
    path.write_bytes(data)
    main(["check", str(path)])
    out, err = capsys.readouterr()
    assert err == ""
    return out.splitlines()


def _line(length: int) -> bytes:
    """A valid command of exactly ``length`` bytes: one half-step, zero-padded."""
    head, tail = b"C!W!0,N,H,", b",1"
    return head + b"0" * (length - len(head) - len(tail) - 1) + b"1" + tail


def test_the_limit_counts_bytes_before_the_dropped_cr(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    longest = _line(4096)
    assert len(longest) == 4096
    data = longest + b"\r\n" + _line(4097) + b"\r\n" + longest + b"\r\r\n" + b"I!!\n"
    assert _check(capsys, tmp_path, data) == [
        "1: OK C!W!0,N,H,1,1",
        f"2: {OVERLONG}",
        # 4096 bytes and a second '\r': only one is dropped, so 4097 are left
        f"3: {OVERLONG}",
        "4: OK I!!",
    ]


def test_the_limit_is_in_bytes_not_characters(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    e_acute = "\u00e9".encode()  # two bytes in UTF-8
    data = e_acute * 2048 + b"\n" + e_acute * 2049 + b"\n"
    assert _check(capsys, tmp_path, data) == [
        f"1: ERR column 1: byte 0xC3 {NOT_ALLOWED}",
        f"2: {OVERLONG}",
    ]


def test_a_bad_byte_is_reported_at_its_own_column(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = (
        _line(4096)[:-1]
        + b"\x7f\n"  # the last byte of the longest line
        + b"\r\r\n"  # one '\r' dropped, the other is the whole line
        + b"\rI!!\n"
        + b"C!W!0,L,H\r,1,1\n"
        + b"I!\x00!\n"
    )
    assert _check(capsys, tmp_path, data) == [
        f"1: ERR column 4096: byte 0x7F {NOT_ALLOWED}",
        f"2: ERR column 1: byte 0x0D {NOT_ALLOWED}",
        f"3: ERR column 1: byte 0x0D {NOT_ALLOWED}",
        f"4: ERR column 10: byte 0x0D {NOT_ALLOWED}",
        f"5: ERR column 3: byte 0x00 {NOT_ALLOWED}",
    ]


def test_columns_of_faults_that_are_the_first_in_their_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = (
        b"C!W!0,L,H,1,1|1,L,H,1,1|1,R,H,1,1\n"
        b"C!N!A,N,S,1,1|0,L,H,1,1\n"
        b"C!W!0,L,H,1.5.,1\n"
        b"C!W!0,L,H,1-,1\n"
        b"C!W!!\n"
        b"0,L,H,1,1!W!\n"
        b"C!W!0,L,H,1,\n"
    )
    assert _check(capsys, tmp_path, data) == [
        "1: ERR column 25: motor 1 already has an instruction in this set",
        "2: ERR column 15: motor A already gives every motor an instruction in this set",
        "3: ERR column 14: value must be a plain decimal number (digits and at most one '.'), "
        "got '1.5.'",
        "4: ERR column 12: value takes no sign, got '1-'",
        "5: ERR column 5: motor must be one of 0, 1, 2, 3, 4, 5, A, got '!'",
        "6: ERR column 10: unexpected '!': the instruction set has none",
        "7: ERR column 13: period is missing; expected a decimal number",
    ]
