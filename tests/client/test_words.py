"""The client's builders of the server words: ``home_switches``,
``home_here``, ``status`` (docs/client.md), and the deprecated ``home``."""

from __future__ import annotations

import pytest

from halfstep.client import builders, home_here, home_switches, status
from halfstep.protocol.model import Motor
from halfstep.protocol.words import HomeHere, HomeSwitch, StatusQuery, word_of


def test_lines() -> None:
    assert home_switches() == "HOME"
    assert home_switches(1) == "HOME 1"
    assert home_switches([2, Motor(0)]) == "HOME 2,0"
    assert home_switches("A") == "HOME"
    assert home_here() == "HOME HERE"
    assert home_here((5, "1")) == "HOME HERE 5,1"
    assert status() == "STATUS"
    assert word_of(home_switches([2, 0])) == HomeSwitch((Motor(2), Motor(0)))
    assert word_of(home_here(3)) == HomeHere((Motor(3),))
    assert word_of(status()) == StatusQuery()


@pytest.mark.parametrize(
    ("motors", "error", "message"),
    [
        ([1, 1], ValueError, "home_switches: motor 1 is named twice"),
        ([], ValueError, "home_switches: name at least one motor"),
        (7, ValueError, "motor must be 0 to 5"),
        ([1, "A"], ValueError, "home_switches: name motors 0 to 5"),
        (1.5, TypeError, "motor must be a Motor"),
    ],
)
def test_bad_motors(motors: object, error: type[Exception], message: str) -> None:
    with pytest.raises(error, match=message):
        home_switches(motors)  # type: ignore[arg-type]


def test_home_is_deprecated_for_to_zero() -> None:
    with pytest.warns(DeprecationWarning, match="to_zero"):
        assert builders.home(1) == builders.to_zero(1)
