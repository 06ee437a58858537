"""Talk to ``halfstep serve`` from Python, without formatting a line by hand.

    from halfstep.client import Client, move, append

    with Client() as arm:                     # 127.0.0.1:7600, 5 s timeout
        arm.move(0, degrees=-40)              # C!W!0,L,D,40,1
        arm.send(append(move(1, seconds=5.2, period=3)))  # A!W!1,R,S,5.2,3
        print(arm.counters())                 # (-455, 0, 0, 0, 0, 0)

``Client`` blocks; ``AsyncClient`` is the same over asyncio. The builders
(``move``, ``jog``, ``stop``, ``to_zero``, ``instruction``, ``cancel``,
``append``, ``merge``, ``info``, ``reset_counters``, ``reinit``) return typed
commands from ``halfstep.protocol``. See docs/client.md.
"""

from halfstep.client import builders
from halfstep.client.aio import AsyncClient

# The builders are the client's: ``builders.__all__`` is their one list.
from halfstep.client.builders import *  # noqa: F403
from halfstep.client.sync import Client
from halfstep.client.wire import (
    DEFAULT_HOST,
    DEFAULT_PORT,
    DEFAULT_TIMEOUT,
    STOP_ALL,
    ClientError,
    ClientTimeout,
    CommandError,
    ConnectError,
    ConnectionLost,
    Sendable,
)
from halfstep.protocol.model import Motor, Rotation, Unit, WaitMode
from halfstep.protocol.replies import Counters, Error, Ok, Reply

__all__ = [
    "DEFAULT_HOST",
    "DEFAULT_PORT",
    "DEFAULT_TIMEOUT",
    "STOP_ALL",
    "AsyncClient",
    "Client",
    "ClientError",
    "ClientTimeout",
    "CommandError",
    "ConnectError",
    "ConnectionLost",
    "Counters",
    "Error",
    "Motor",
    "Ok",
    "Reply",
    "Rotation",
    "Sendable",
    "Unit",
    "WaitMode",
]
__all__ += builders.__all__
