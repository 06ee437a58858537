"""A recording fake of the ``gpiod`` (libgpiod v2) API, for the GPIO driver's tests.

It offers exactly what the driver uses: ``Chip`` (``get_info``,
``line_offset_from_id``, ``request_lines``, ``get_line_info``, ``close``),
``LineSettings``, ``line.Direction`` / ``line.Value`` / ``line.Edge`` /
``line.Bias`` and ``EdgeEvent``. Every ``set_values`` call is recorded with
the fake clock's time, in the order made, and the chip keeps each line's
physical level (``active_low`` honoured). An input line is driven from
outside with ``FakeGpiod.drive(offset, level)``: a request with edge
detection then has an edge event waiting (``wait_edge_events``,
``read_edge_events``), and ``get_value`` reads the new level.
"""

from __future__ import annotations

import enum
import errno
import types
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any


class Value(enum.Enum):
    INACTIVE = 0
    ACTIVE = 1


class Direction(enum.Enum):
    AS_IS = 1
    INPUT = 2
    OUTPUT = 3


class Edge(enum.Enum):
    NONE = 1
    RISING = 2
    FALLING = 3
    BOTH = 4


class Bias(enum.Enum):
    AS_IS = 1
    UNKNOWN = 2
    DISABLED = 3
    PULL_UP = 4
    PULL_DOWN = 5


@dataclass
class LineSettings:
    direction: Direction = Direction.AS_IS
    edge_detection: Edge = Edge.NONE
    bias: Bias = Bias.AS_IS
    active_low: bool = False
    debounce_period: object = None
    output_value: Value = Value.INACTIVE


@dataclass(frozen=True)
class EdgeEvent:
    class Type(enum.Enum):
        RISING_EDGE = 1
        FALLING_EDGE = 2

    event_type: Type
    timestamp_ns: int
    line_offset: int


@dataclass(frozen=True)
class ChipInfo:
    name: str
    label: str
    num_lines: int


@dataclass(frozen=True)
class LineInfo:
    offset: int
    used: bool
    consumer: str


@dataclass(frozen=True)
class Write:
    t_ns: int
    values: dict[int, int]  # offset -> logical 0/1
    request: int = 0  # which request wrote it: its index in ``FakeGpiod.requests``


@dataclass
class FakeChipState:
    path: str
    name: str
    label: str
    num_lines: int = 54
    names: dict[str, int] = field(default_factory=dict)
    busy: dict[int, str] = field(default_factory=dict)  # offset -> consumer
    levels: dict[int, int] = field(default_factory=dict)  # physical level
    active_low: dict[int, bool] = field(default_factory=dict)


class FakeGpiod:
    """Stands in for the ``gpiod`` module; one instance per test."""

    def __init__(self, clock_ns: Callable[[], int] = lambda: 0) -> None:
        self.clock_ns = clock_ns
        self.chips: dict[str, FakeChipState] = {}
        self.writes: list[Write] = []
        self.requests: list[FakeRequest] = []
        self.fail_writes: OSError | None = None
        self.fail_requests: OSError | None = None
        self.line = types.SimpleNamespace(Direction=Direction, Value=Value, Edge=Edge, Bias=Bias)
        self.LineSettings = LineSettings
        self.EdgeEvent = EdgeEvent
        self.add_chip("/dev/gpiochip0", "gpiochip0", "pinctrl-fake")

    def add_chip(self, path: str, name: str, label: str, num_lines: int = 54) -> FakeChipState:
        state = FakeChipState(path, name, label, num_lines)
        self.chips[path] = state
        return state

    def Chip(self, path: str) -> FakeChip:  # the module names its class so
        if path not in self.chips:
            raise FileNotFoundError(errno.ENOENT, "No such file or directory", path)
        return FakeChip(self, self.chips[path])

    @property
    def live_requests(self) -> list[FakeRequest]:
        return [r for r in self.requests if not r.released]

    def drive(self, offset: int, level: int) -> None:
        """An input line goes to physical ``level`` (a switch, from outside):
        the requests that watch its edges get an event for the logical change."""
        state = next(iter(self.chips.values()))
        old = state.levels.get(offset, 0)
        state.levels[offset] = level
        if old == level:
            return
        for request in self.live_requests:
            settings = request.config.get(offset)
            if settings is None or settings.edge_detection is Edge.NONE:
                continue
            logical = level ^ int(settings.active_low)
            kind = EdgeEvent.Type.RISING_EDGE if logical else EdgeEvent.Type.FALLING_EDGE
            request.events.append(EdgeEvent(kind, self.clock_ns(), offset))

    def levels(self, offsets: tuple[int, ...]) -> tuple[int, ...]:
        """The physical level of each line, from the first chip."""
        state = next(iter(self.chips.values()))
        return tuple(state.levels.get(o, 0) for o in offsets)


class FakeChip:
    def __init__(self, gpiod: FakeGpiod, state: FakeChipState) -> None:
        self._gpiod = gpiod
        self._state = state
        self.closed = False

    def __enter__(self) -> FakeChip:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.closed = True

    def get_info(self) -> ChipInfo:
        s = self._state
        return ChipInfo(s.name, s.label, s.num_lines)

    def line_offset_from_id(self, id: int | str) -> int:
        if isinstance(id, str):
            if id in self._state.names:
                return self._state.names[id]
            try:
                id = int(id)
            except ValueError:
                raise OSError(errno.ENOENT, "No such file or directory") from None
        if not 0 <= id < self._state.num_lines:
            raise ValueError("line offset of out range")
        return id

    def get_line_info(self, offset: int) -> LineInfo:
        consumer = self._state.busy.get(offset, "")
        return LineInfo(offset, bool(consumer), consumer)

    def request_lines(self, config: dict[Any, LineSettings], consumer: str) -> FakeRequest:
        if self._gpiod.fail_requests is not None:
            raise self._gpiod.fail_requests
        for offset in config:
            if self._state.busy.get(offset):
                raise OSError(errno.EBUSY, "Device or resource busy")
        request = FakeRequest(self._gpiod, self._state, dict(config), consumer)
        for offset, settings in config.items():
            self._state.busy[offset] = consumer
            self._state.active_low[offset] = settings.active_low
            if settings.direction is Direction.INPUT:
                continue  # its level is the outside's (FakeGpiod.drive)
            logical = 1 if settings.output_value is Value.ACTIVE else 0
            self._state.levels[offset] = logical ^ int(settings.active_low)
        self._gpiod.requests.append(request)
        return request


class FakeRequest:
    def __init__(
        self, gpiod: FakeGpiod, state: FakeChipState, config: dict[int, LineSettings], consumer: str
    ) -> None:
        self._gpiod = gpiod
        self._state = state
        self.config = config
        self.consumer = consumer
        self.released = False
        self.index = len(gpiod.requests)
        self.events: list[EdgeEvent] = []

    def get_value(self, offset: int) -> Value:
        if self.released:
            raise RuntimeError("request released")
        level = self._state.levels.get(offset, 0) ^ int(self.config[offset].active_low)
        return Value.ACTIVE if level else Value.INACTIVE

    def wait_edge_events(self, timeout: object = None) -> bool:
        return bool(self.events)

    def read_edge_events(self, max_events: int | None = None) -> list[EdgeEvent]:
        events, self.events = self.events, []
        return events

    def set_values(self, values: dict[int, Value]) -> None:
        if self.released:
            raise RuntimeError("request released")
        if self._gpiod.fail_writes is not None:
            raise self._gpiod.fail_writes
        logical = {}
        for offset, value in values.items():
            if offset not in self.config:
                raise ValueError(f"line {offset} not requested")
            bit = 1 if value is Value.ACTIVE else 0
            logical[offset] = bit
            self._state.levels[offset] = bit ^ int(self._state.active_low[offset])
        self._gpiod.writes.append(Write(self._gpiod.clock_ns(), logical, self.index))

    def release(self) -> None:
        if not self.released:
            self.released = True
            for offset in self.config:
                if self._state.busy.get(offset) == self.consumer:
                    del self._state.busy[offset]
