"""Poses: the six counters under a name, in a file beside the configuration (docs/teach.md).

Where the file is (``poses_path``): ``$HALFSTEP_POSES`` if set; else beside
the configuration file, ``arm.toml`` giving ``arm.poses.toml``; else, with no
configuration file, ``$XDG_CONFIG_HOME/halfstep/poses.toml`` (by default
``~/.config/halfstep/poses.toml``). It is TOML, one table, written whole
(to a temporary file, then renamed over the old one, so a crash never leaves
half a file):

    [poses]
    home = [0, 0, 0, 0, 0, 0]
    over-table = [-1024, 341, -512, 0, 0, 400]

``move_to`` is the one set that brings the arm from its counters to a pose:
each motor that must move goes the half-steps between, either all at full
speed or each at its own period so that all arrive together.
"""

from __future__ import annotations

import os
import re
import tempfile
import tomllib
from collections.abc import Mapping, Sequence
from decimal import ROUND_FLOOR, Decimal
from pathlib import Path

from halfstep.errors import HalfstepError
from halfstep.protocol.arm import ArmSpec
from halfstep.protocol.model import MOTORS

ENV_VAR = "HALFSTEP_POSES"
# Names a TOML bare key, a URL path segment and a shell word all take as is.
NAME = re.compile(r"[A-Za-z0-9_-]{1,40}")
# Far more than a teach pendant's list; keeps the file small and the panel's list usable.
MAX_POSES = 500
# A counter is a signed 64-bit integer (docs/protocol.md, section 4).
_COUNTER_LIMIT = 2**63
# Places of the periods of a move where all arrive together: the arrival
# differs by at most a millionth of the move's time.
_PERIOD_PLACES = Decimal("0.000001")

_HEADER = """\
# halfstep poses: the six half-step counters of each pose, by name (docs/teach.md).
# Written by the web panel and `halfstep pose save`; safe to edit by hand.
"""


class PoseError(HalfstepError):
    """A bad pose name, a pose that is not there, or a poses file that cannot be used."""


def poses_path(config_source: str | None, environ: Mapping[str, str] | None = None) -> Path:
    """Where the poses live for a configuration file (``None``: no file)."""
    env = os.environ if environ is None else environ
    explicit = env.get(ENV_VAR)
    if explicit:
        return Path(explicit)
    if config_source is not None:
        config = Path(config_source)
        return config.with_name(f"{config.stem}.poses.toml")
    base = env.get("XDG_CONFIG_HOME") or str(Path(env.get("HOME") or Path.home()) / ".config")
    return Path(base) / "halfstep" / "poses.toml"


def check_name(name: str) -> str:
    if not NAME.fullmatch(name):
        raise PoseError(f"a pose name is 1 to 40 letters, digits, '-' or '_', got {name[:60]!r}")
    return name


def check_counters(counters: object) -> tuple[int, ...]:
    if (
        not isinstance(counters, list | tuple)
        or len(counters) != len(MOTORS)
        or not all(type(c) is int and -_COUNTER_LIMIT <= c < _COUNTER_LIMIT for c in counters)
    ):
        raise PoseError(f"a pose is {len(MOTORS)} integer counters, got {str(counters)[:80]}")
    return tuple(counters)


class PoseFile:
    """The poses file at ``path``: read it, save or delete one pose."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def load(self) -> dict[str, tuple[int, ...]]:
        """Every pose, by name; ``{}`` when the file does not exist yet."""
        try:
            with open(self.path, "rb") as file:
                data = tomllib.load(file)
        except FileNotFoundError:
            return {}
        except OSError as error:
            raise PoseError(f"{self.path}: cannot read it: {error.strerror or error}") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
            raise PoseError(f"{self.path}: not valid TOML: {error}") from None
        unknown = set(data) - {"poses"}
        if unknown:
            raise PoseError(f"{self.path}: {sorted(unknown)[0]}: unknown key; the file has [poses]")
        table = data.get("poses", {})
        if not isinstance(table, dict):
            raise PoseError(f"{self.path}: poses: must be a table of name = [six counters]")
        poses: dict[str, tuple[int, ...]] = {}
        for name, counters in table.items():
            try:
                poses[check_name(name)] = check_counters(counters)
            except PoseError as error:
                raise PoseError(f"{self.path}: poses.{name}: {error}") from None
        return poses

    def get(self, name: str) -> tuple[int, ...]:
        poses = self.load()
        try:
            return poses[check_name(name)]
        except KeyError:
            known = ", ".join(sorted(poses)) or "none yet"
            raise PoseError(f"no pose {name!r} in {self.path} (poses: {known})") from None

    def save(self, name: str, counters: Sequence[int]) -> None:
        poses = self.load()
        poses[check_name(name)] = check_counters(list(counters))
        if len(poses) > MAX_POSES:
            raise PoseError(f"{self.path}: already {MAX_POSES} poses; delete some first")
        self._write(poses)

    def delete(self, name: str) -> bool:
        """Remove a pose; ``False`` if there was none of that name."""
        poses = self.load()
        if poses.pop(check_name(name), None) is None:
            return False
        self._write(poses)
        return True

    def _write(self, poses: Mapping[str, tuple[int, ...]]) -> None:
        lines = [_HEADER, "[poses]"]
        lines += [f"{name} = [{', '.join(map(str, c))}]" for name, c in sorted(poses.items())]
        text = "\n".join(lines) + "\n"
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd, temporary = tempfile.mkstemp(prefix=".poses-", dir=self.path.parent)
            try:
                with os.fdopen(fd, "w", encoding="ascii") as file:
                    file.write(text)
                os.replace(temporary, self.path)
            except BaseException:
                Path(temporary).unlink(missing_ok=True)
                raise
        except OSError as error:
            raise PoseError(f"{self.path}: cannot write it: {error.strerror or error}") from None


def _period_text(period: Decimal) -> str:
    return format(period.normalize(), "f")


def move_ns(current: Sequence[int], target: Sequence[int], arm: ArmSpec) -> int:
    """How long ``move_to``'s set takes, either way: the longest move at full speed."""
    return max(
        (abs(target[m] - current[m]) * arm[m].interval_ns(Decimal(1)) for m in MOTORS), default=0
    )


def move_to(
    current: Sequence[int], target: Sequence[int], arm: ArmSpec, *, together: bool = True
) -> str | None:
    """The ``C!W!`` set from ``current`` to ``target``, or ``None`` if already there.

    ``together``: the motor with the longest move at full speed goes at period
    1 and every other at the period that makes its move last as long, so all
    arrive at once; else every motor goes at full speed (period 1).
    """
    moves = [(m, target[m] - current[m]) for m in MOTORS if target[m] != current[m]]
    if not moves:
        return None
    full_ns = {m: abs(delta) * arm[m].interval_ns(Decimal(1)) for m, delta in moves}
    longest = max(full_ns.values())
    parts = []
    for motor, delta in moves:
        period = Decimal(1)
        if together and full_ns[motor] < longest:
            period = (Decimal(longest) / Decimal(full_ns[motor])).quantize(
                _PERIOD_PLACES, rounding=ROUND_FLOOR
            )
            period = max(period, Decimal(1))
        direction = "R" if delta > 0 else "L"
        parts.append(f"{motor.value},{direction},H,{abs(delta)},{_period_text(period)}")
    return "C!W!" + "|".join(parts)
