"""Why the MCU's serial port would not open, in one line that says what to check.

pyserial words a missing port as ``[Errno 2] could not open port P: [Errno 2]
No such file or directory: 'P'``; a wrong path in the configuration then
looked like the board's fault. Here each cause is named with the path once
(docs/klipper.md, section 3): a path that does not exist lists the boards
that do, a permission error names the ``dialout`` group. Only a busy port
is worth waiting for (the firmware restarting, another program closing it);
the others fail at once. ``read_port`` is how both serial drivers (klipper,
avr) read the open port without blocking.
"""

from __future__ import annotations

import errno
import glob
import os
import select

# udev's stable names for USB serial devices; the kernel's own ones otherwise.
BY_ID = "/dev/serial/by-id"
_KERNEL_NAMES = ("/dev/ttyACM*", "/dev/ttyUSB*", "/dev/ttyAMA*")
_MAX_LISTED = 6  # more boards than that on one machine: the first few say enough

_BUSY = (errno.EBUSY, errno.EAGAIN, errno.EWOULDBLOCK)


def candidates() -> list[str]:
    """The serial ports this machine has: ``/dev/serial/by-id/*``, else ``/dev/tty{ACM,USB}*``."""
    found = sorted(glob.glob(f"{BY_ID}/*"))
    if not found:
        for pattern in _KERNEL_NAMES:
            found += sorted(glob.glob(pattern))
    return found


def open_failure(path: str, error: Exception) -> tuple[str, bool]:
    """The message for ``error`` opening ``path``, and whether waiting may help."""
    start = f"cannot open the MCU's serial port {path}"
    if isinstance(error, ValueError):  # pyserial's word for a setting it cannot use
        return f"{start}: {error}", False
    code = getattr(error, "errno", None)
    text = str(error).lower()
    if code == errno.ENOENT:
        return (
            f"{start}: no such file; is the board plugged in, and is the path right? {_found()}",
            False,
        )
    if code in (errno.EACCES, errno.EPERM):
        return (
            f"{start}: permission denied; add your user to the dialout group "
            "(sudo usermod -aG dialout $USER, then log in again)"
        ), False
    if code in _BUSY or "lock" in text:
        return (
            f"{start}: it is in use by another program (klippy, a serial console, "
            "another halfstep); stop it first"
        ), True
    if code == errno.EISDIR:
        return f"{start}: it is a directory, not a serial port; {_found()}", False
    if code == errno.ENOTTY or "inappropriate ioctl" in text:
        return f"{start}: it is not a serial port; {_found()}", False
    reason = getattr(error, "strerror", None) or str(error)
    return f"{start}: {reason}", True


def read_port(fd: int) -> bytes | None:
    """What the raw tty ``fd`` has: ``None`` for nothing now, ``b""`` once it hung up.

    A tty in raw mode reads nothing when there is nothing; a port that is gone
    is readable (hung up) and still reads nothing, so an empty read is asked
    again only when ``select`` says there is something. Any other ``OSError``
    is the caller's to name.
    """
    try:
        data = os.read(fd, 4096)
        if data or not select.select([fd], [], [], 0)[0]:
            return data or None
        return os.read(fd, 4096)
    except (BlockingIOError, InterruptedError):
        return None


def _found() -> str:
    ports = candidates()
    if not ports:
        return f"no serial port found ({BY_ID}/ lists a board once it is plugged in)"
    more = f", and {len(ports) - _MAX_LISTED} more" if len(ports) > _MAX_LISTED else ""
    return f"serial ports here: {', '.join(ports[:_MAX_LISTED])}{more}"
