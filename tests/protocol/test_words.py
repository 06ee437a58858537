"""The server words' grammar (protocol/words.py): ``STATUS``, ``HOME``,
``HOME 1,2``, ``HOME HERE [1,2]``, read and written back."""

from __future__ import annotations

import pytest

from halfstep.protocol.model import MOTORS, Motor
from halfstep.protocol.replies import Error
from halfstep.protocol.words import (
    HomeHere,
    HomeSwitch,
    StatusQuery,
    command_of,
    format_word,
    word_of,
)


@pytest.mark.parametrize(
    ("line", "word", "canonical"),
    [
        ("STATUS", StatusQuery(), "STATUS"),
        ("status", StatusQuery(), "STATUS"),
        ("HOME", HomeSwitch(None), "HOME"),
        ("Home 2,1", HomeSwitch((Motor(2), Motor(1))), "HOME 2,1"),
        ("HOME HERE", HomeHere(MOTORS), "HOME HERE"),
        ("home here 0,5", HomeHere((Motor(0), Motor(5))), "HOME HERE 0,5"),
    ],
)
def test_words_read_and_write_back(line: str, word: object, canonical: str) -> None:
    assert word_of(line) == word
    assert format_word(word) == canonical  # type: ignore[arg-type]
    assert word_of(canonical) == word


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("STATUS now", "STATUS takes nothing after it"),
        ("HOME 6", "no such motor: 6; motors are 0 to 5"),
        ("HOME 12", "no such motor: 12; motors are 0 to 5"),
        ("HOME 1,1", "motor 1 is named twice"),
        ("HOME 1, 2", "malformed HOME line"),
        ("HOME HERE x", "malformed HOME HERE line"),
    ],
)
def test_malformed_words_are_errors(line: str, message: str) -> None:
    reply = word_of(line)
    assert isinstance(reply, Error)
    assert reply.message.startswith(message)


@pytest.mark.parametrize("line", ["C!!", "I!!", "HOMEX", "SET", "H"])
def test_other_lines_are_no_word(line: str) -> None:
    assert word_of(line) is None


def test_a_word_has_no_command() -> None:
    assert command_of(StatusQuery()) is None
