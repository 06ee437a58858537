"""Typed commands from plain Python arguments, so a frontend never formats a line.

Two kinds of builder (docs/client.md, "Builders"):

- instruction builders, ``move``, ``jog``, ``stop``, ``home`` and the general
  ``instruction``, return one ``Instruction`` (``motor,rotation,unit,value,period``);
- command builders, ``cancel``, ``append`` and ``merge``, gather instructions
  into a ``ChainModifier``; ``info``, ``reset_counters`` and ``reinit`` return
  the special actions.

A client sends a bare ``Instruction`` as the protocol reads a bare instruction
set: ``C!W!`` (``cancel``). Every builder validates what it builds with
``halfstep.protocol.check`` against an ``ArmSpec`` (the default arm unless one
is passed), so an ``Instruction`` or command from here is one the parser would
accept; the server, with its own configuration, stays the final judge.

Numbers may be ``int``, ``str`` (a plain decimal such as ``"5.25"``),
``Decimal`` or ``Fraction`` (one with an exact decimal form). A ``float`` is
taken at its ``repr``, through ``Decimal(repr(x))``: ``0.1`` means exactly
``0.1``, what was typed, never the binary value ``0.1000000000000000055...``.
``nan`` and the infinities are refused. Trailing zeros after the point are
dropped, so the line is the shortest exact one (``40.0`` is sent as ``40``).
Bad arguments raise ``TypeError`` (wrong kind of value, wrong combination of
arguments) or ``ValueError`` (right kind, bad value), saying which argument.

What a builder returns shows the line it stands for: ``str(move(0, degrees=-40))``
is ``0,L,D,40,1`` and ``repr(cancel(...))`` is ``Chain('C!W!0,L,D,40,1')``,
not a dump of fields. These are subclasses of the protocol's classes that
change only that: equal to (and hashed as) the parser's object for the same
line.

Where they live: ``values.py`` (what builders take: motors, numbers, wait
modes), ``shown.py`` (what they return, and the parser's check),
``chain.py`` (instructions and the chain's commands) and ``words.py`` (the
server's words: ``HOME``, ``HOME HERE``, ``STATUS``). ``__all__`` here is
the one list of them: ``halfstep.client`` re-exports it, and the clients'
methods (``halfstep/client/methods.py``) call them as ``builders.move``.
"""

from __future__ import annotations

from halfstep.client.builders.chain import HOME_DEPRECATED as HOME_DEPRECATED
from halfstep.client.builders.chain import Part as Part
from halfstep.client.builders.chain import (
    append,
    as_command,
    cancel,
    home,
    info,
    instruction,
    jog,
    merge,
    move,
    reinit,
    reset_counters,
    stop,
    to_zero,
)
from halfstep.client.builders.values import (
    ALL,
    MotorLike,
    Number,
    as_decimal,
    as_motor,
)
from halfstep.client.builders.values import DirectionLike as DirectionLike
from halfstep.client.builders.values import WaitLike as WaitLike
from halfstep.client.builders.words import MotorsLike as MotorsLike
from halfstep.client.builders.words import home_here, home_switches, status

__all__ = [
    "ALL",
    "MotorLike",
    "Number",
    "append",
    "as_command",
    "as_decimal",
    "as_motor",
    "cancel",
    "home",
    "home_here",
    "home_switches",
    "info",
    "instruction",
    "jog",
    "merge",
    "move",
    "reinit",
    "reset_counters",
    "status",
    "stop",
    "to_zero",
]
