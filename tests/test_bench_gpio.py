"""The gpio lateness bench's figures (bench/gpio.py): which steps count as
apart from the others, and the tests its rounds are read with."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

# The benches are run from the checkout (python -m bench.gpio), not installed.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.gpio import APART_NS, apart_lateness, rank_test, ranks, sign_test


def test_steps_near_another_instant_are_not_apart_but_steps_of_one_instant_are() -> None:
    late = [
        (0, 5),
        (0, 6),  # the same instant: one write, still apart
        (APART_NS, 7),  # exactly APART_NS after: apart
        (3 * APART_NS, 8),
        (3 * APART_NS + APART_NS - 1, 9),  # just under APART_NS after: neither is apart
        (10 * APART_NS, 10),
    ]
    assert apart_lateness(late) == [5, 6, 7, 10]


@pytest.mark.parametrize(
    ("wins", "n", "p"),
    [
        (7, 15, 1.0),  # as even as 15 pairs can split
        (3, 15, 1_152 / 2**15),  # 2 * (1 + 15 + 105 + 455) / 2**15
        (15, 15, 2 / 2**15),
        (0, 10, 2 / 2**10),
        (5, 10, 1.0),
        (0, 0, 1.0),
    ],
)
def test_the_sign_test_is_the_two_sided_binomial_tail(wins: int, n: int, p: float) -> None:
    assert sign_test(wins, n) == pytest.approx(p)


def test_ranks_within_a_group_share_a_tie() -> None:
    groups = [[3.0, 1.0, 2.0], [1.0, 5.0, 5.0], [2.0, 2.0, 2.0]]
    assert ranks(groups, 0) == [3, 1, 2]
    assert ranks(groups, 1) == [1, 2.5, 2]


@pytest.mark.parametrize(
    ("observed", "p"),
    [
        ([3], 1 / 3),
        ([2], 2 / 3),
        ([1], 1.0),
        ([3, 3], 1 / 9),
        ([3, 2], 3 / 9),  # sums 5 and 6 of the nine orders: (2,3), (3,2), (3,3)
        ([2.5, 3], 3 / 9),  # a tie's half rank counts as the lower
        ([], 1.0),
    ],
)
def test_the_rank_test_is_the_exact_upper_tail_of_uniform_ranks(
    observed: list[float], p: float
) -> None:
    assert rank_test(observed) == pytest.approx(p)


def test_a_kind_always_latest_is_found_later_and_one_in_the_middle_is_not() -> None:
    assert rank_test([3] * 4) == pytest.approx(3**-4)
    assert rank_test([2] * 24) > 0.05
