"""Hypothesis strategies for protocol lines, shared by the property tests.

``chain_line`` draws an ``action!waitMode!instructionSet`` line over a few
motors, and now and then one of ``words`` instead (``C!!``, ``STATUS``,
``HOME HERE`` ...); each test says which units, values and periods its
property is about.
"""

from __future__ import annotations

from collections.abc import Sequence

from hypothesis import strategies as st


@st.composite
def instruction(
    draw: st.DrawFn,
    motor: str,
    *,
    values: st.SearchStrategy[str],
    units: str = "HDSU",
    periods: Sequence[str] = ("1", "2"),
) -> str:
    """``motor,rotation,unit,value,period``: ``I`` always back in ``U``, a
    ``U`` always with the value 0 (as the protocol asks)."""
    rotation = draw(st.sampled_from("LRNI"))
    unit = "U" if rotation == "I" else draw(st.sampled_from(units))
    value = "0" if unit == "U" else draw(values)
    return f"{motor},{rotation},{unit},{value},{draw(st.sampled_from(periods))}"


@st.composite
def chain_line(
    draw: st.DrawFn,
    *,
    values: st.SearchStrategy[str],
    units: str = "HDSU",
    periods: Sequence[str] = ("1", "2"),
    actions: str = "CAM",
    motors: str = "0123",
    most: int = 3,
    words: Sequence[str] = (),
    one_word_in: int = 10,
) -> str:
    """A chain line over 1 to ``most`` of ``motors`` (each at most once), or,
    once in ``one_word_in`` draws, one of ``words``."""
    if words and draw(st.integers(0, one_word_in - 1)) == 0:
        return draw(st.sampled_from(words))
    chosen = draw(st.lists(st.sampled_from(motors), min_size=1, max_size=most, unique=True))
    body = "|".join(
        draw(instruction(motor, values=values, units=units, periods=periods)) for motor in chosen
    )
    return f"{draw(st.sampled_from(actions))}!{draw(st.sampled_from('WND'))}!{body}"
