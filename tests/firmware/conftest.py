"""The firmware tests' fixtures: the ELFs (sim.py) and their origins (board.py)."""

from __future__ import annotations

import pytest

from halfstep.robots.avr import firmware

from .board import lone_step_origin
from .sim import Built, built, mcu  # noqa: F401  (fixtures)

# The driver on the board in lockstep: the board's handshake at open runs
# free, so what the link measures then (its round trip) follows the host's
# load, and with tests side by side six ramps at 250000 baud once got a block
# retransmitted and a step 3 ms late. `make test` runs these alone, after.
_ALONE = ("test_driver.py", "test_contract.py")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if item.path.name in _ALONE and item.path.parent.name == "firmware":
            item.add_marker(pytest.mark.serial)


@pytest.fixture(scope="session")
def fast(built: Built, tmp_path_factory: pytest.TempPathFactory) -> tuple[Built, int]:  # noqa: F811
    """The ELF at 1,000,000 baud, and its cycle-minus-tick of a lone step."""
    directory = tmp_path_factory.mktemp("avr-fast")
    fast = Built(firmware.build(directory / "fast", baud=1_000_000), built.harness)
    return fast, lone_step_origin(fast, directory)


@pytest.fixture(scope="session")
def default_baud(built: Built, tmp_path_factory: pytest.TempPathFactory) -> tuple[Built, int]:  # noqa: F811
    """The ELF as ``halfstep firmware build`` makes it (250000 baud), and its origin."""
    return built, lone_step_origin(built, tmp_path_factory.mktemp("avr-250k"))
