"""The clients' tests: what the blocking and the asyncio client both expect."""

from halfstep.client import Counters, Error

UNIT_T = Error("column 9: unit must be one of H, D, S, U, got 'T'")


def counters(base: int = 0) -> Counters:
    """The reply to ``I!!``: the base at ``base``, every other motor at 0."""
    return Counters((base, 0, 0, 0, 0, 0))
