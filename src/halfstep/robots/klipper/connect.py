"""Connecting to the MCU and configuring it (``open`` and ``reinit``).

How this works. ``Connector.connect`` opens the port, syncs the transport
(a probe block), downloads the data dictionary (``identify``), checks it
has every command the driver needs and every pin the configuration names,
syncs the clocks and reads ``get_config``. Then, by what the MCU says:

- shut down: its firmware is restarted (``config_reset`` on the Linux MCU,
  ``reset`` on the others) and the connection begins again;
- configured with another configuration (its CRC differs): the same, after
  an ``emergency_stop``;
- configured with this very configuration (a second host, a re-init): it is
  reused as it is;
- not configured: one stepper, one trsync, (if wired) one enable pin and
  (if it has a switch, ``[motor.N] endstop``) one endstop per motor, then
  ``finalize_config`` with the CRC.

Last, every endstop is disarmed, every motor stopped (``trsync_trigger``)
and its position read, and every switch's pin read (``endstop_query_state``):
nothing is left moving or sampling from an earlier session. Three attempts at most,
each within ``connect_timeout_s`` on the host clock.
"""

from __future__ import annotations

import contextlib
import logging
import zlib
from collections.abc import Sequence

from halfstep.config.klipper import KlipperSettings
from halfstep.robots.base import RobotError
from halfstep.robots.klipper.axis import Axis
from halfstep.robots.klipper.codec import IDENTIFY, CodecError, Dictionary, Message
from halfstep.robots.klipper.link import Link, PortLost
from halfstep.robots.klipper.runstate import AxisContext

log = logging.getLogger(__name__)

# Move queue entries left free (the firmware needs none, but a margin costs
# nothing).
QUEUE_RESERVE = 4
# The dictionary is asked for in pieces this long.
IDENTIFY_CHUNK = 40
# After a firmware restart: the board re-enumerates, the Linux MCU re-executes.
RESTART_PAUSE_NS = 50_000_000
ATTEMPTS = 3
REQUIRED = (
    "get_uptime",
    "get_clock",
    "get_config",
    "allocate_oids",
    "finalize_config",
    "config_stepper",
    "queue_step",
    "set_next_step_dir",
    "reset_step_clock",
    "stepper_get_position",
    "stepper_stop_on_trigger",
    "config_trsync",
    "trsync_start",
    "trsync_set_timeout",
    "trsync_trigger",
)
# What homing on switches needs besides (a motor with an endstop).
REQUIRED_FOR_SWITCHES = ("config_endstop", "endstop_home", "endstop_query_state")


class Connector:
    """Brings the MCU up on a ``Link`` and configures the axes on it."""

    def __init__(self, link: Link, axes: Sequence[Axis], ctx: AxisContext) -> None:
        self.link = link
        self.axes = axes
        self.ctx = ctx
        self.move_count = 0
        self.reconfigured = 0  # how often this driver configured the MCU (tests)
        self.restarts = 0  # firmware restarts this driver asked for
        self._crc = 0
        self._freq = 1
        self._identify: dict[int, bytes] = {}
        self._config: Message | None = None

    @property
    def settings(self) -> KlipperSettings:
        return self.link.settings

    def on_message(self, message: Message) -> bool:
        """Take the answers connecting waits for; whether this was one."""
        if message.name == "config":
            self._config = message
        elif message.name == "identify_response":
            # An empty answer at offset 0 is the probe's (a dictionary is never empty).
            data, offset = message.bytes("data"), message.int("offset")
            if data or offset:
                self._identify[offset] = data
        else:
            return False
        return True

    def connect(self, *, allow_restart: bool, first: bool = False) -> None:
        """Connect and configure, or raise ``RobotError`` with the port closed."""
        link = self.link
        deadline = link.clock() + self.settings.connect_timeout_ns
        try:
            for attempt in range(ATTEMPTS):
                last = attempt == ATTEMPTS - 1
                link.open(deadline, wait=not first or attempt > 0)
                self._config = None
                self._handshake(deadline)
                assert self._config is not None
                config = self._config
                if config.int("is_shutdown"):
                    reason = link.shutdown or "unknown reason"
                    if not allow_restart or last:
                        raise RobotError(f"the MCU is shut down ({reason})")
                    log.warning(
                        "klipper: the MCU is shut down (%s): restarting its firmware", reason
                    )
                    self._restart_firmware()
                    continue
                if config.int("is_config") and config.int("crc") != self._crc:
                    if not allow_restart or last:
                        raise RobotError("the MCU holds another configuration; restart it")
                    log.warning(
                        "klipper: the MCU holds another configuration: restarting its firmware"
                    )
                    link.send("emergency_stop")
                    link.request_until(lambda: link.shutdown is not None, deadline)
                    self._restart_firmware()
                    continue
                if not config.int("is_config"):
                    self._configure(deadline)
                else:
                    log.info("klipper: the MCU is configured already (same CRC): reusing it")
                assert self._config is not None
                self.move_count = self._config.int("move_count")
                if self.move_count < 2 * (QUEUE_RESERVE + 6):
                    raise RobotError(
                        f"the MCU's move queue holds only {self.move_count} moves: too few"
                    )
                self._settle_axes(deadline)
                link.listen()
                return
            raise RobotError("the MCU could not be brought up")
        except PortLost as error:
            link.close()
            raise RobotError(str(error)) from None
        except CodecError as error:
            link.close()
            raise RobotError(
                f"the MCU on {self.settings.serial} speaks unexpectedly: {error}"
            ) from None
        except RobotError:
            link.close()
            raise

    def _handshake(self, deadline: int) -> None:
        link = self.link
        # The probe block, then the dictionary.
        link.request_until(lambda: link.transport.synced, deadline)
        self._identify.clear()
        offset = 0
        while True:
            link.send_format(IDENTIFY, offset=offset, count=IDENTIFY_CHUNK)
            link.request_until(lambda o=offset: o in self._identify, deadline)  # type: ignore[misc]
            chunk = self._identify[offset]
            offset += len(chunk)
            if len(chunk) < IDENTIFY_CHUNK:
                break
        data = b"".join(self._identify[o] for o in sorted(self._identify))
        dictionary = Dictionary.from_json(data)
        missing = [name for name in REQUIRED if not dictionary.has(name)]
        if missing:
            raise RobotError(
                "the MCU's firmware lacks " + ", ".join(missing) + " (a Klipper build with "
                "stepper and trsync support is needed)"
            )
        if any(a.settings is not None and a.settings.endstop is not None for a in self.axes):
            missing = [name for name in REQUIRED_FOR_SWITCHES if not dictionary.has(name)]
            if missing:
                raise RobotError(
                    "the MCU's firmware lacks " + ", ".join(missing) + ", which homing on "
                    "its switches needs ([motor.N] endstop): a Klipper build with endstop "
                    "support is needed"
                )
        freq = dictionary.constant("CLOCK_FREQ")
        if not isinstance(freq, int) or freq <= 0:
            raise RobotError("the MCU does not say its CLOCK_FREQ")
        link.dictionary = dictionary
        window = dictionary.constant("RECEIVE_WINDOW")
        if isinstance(window, int) and window > 0:
            link.transport.receive_window = window
        self._freq = freq
        link.sync.reset(freq)
        self.ctx.max_err_ticks = max(1, self.settings.max_error_ns * freq // 1_000_000_000)
        self.ctx.ramp_error_ns = self.settings.ramp_error_ns
        self._check_pins(dictionary)
        self._crc = self._config_crc(dictionary)
        link.sync_clock(deadline)
        self._config = None
        link.send("get_config")
        link.request_until(lambda: self._config is not None, deadline)

    def _check_pins(self, dictionary: Dictionary) -> None:
        pins = dictionary.pins()
        for axis in self.axes:
            if axis.settings is None:
                continue
            for pin in axis.settings.pins():
                if pin not in pins:
                    examples = ", ".join(list(pins)[:6])
                    raise RobotError(
                        f"motor {axis.motor.value}: pin {pin!r} is not one of this MCU's pins "
                        f"({len(pins)} pins, e.g. {examples})"
                    )

    def _config_commands(self, dictionary: Dictionary) -> list[tuple[str, dict[str, int]]]:
        pins = dictionary.pins()
        commands: list[tuple[str, dict[str, int]]] = []
        oid = 0
        for axis in self.axes:
            settings = axis.settings
            if settings is None:
                continue
            axis.feed.oid, axis.feed.trsync = oid, oid + 1
            oid += 2
            if settings.enable_pin is not None:
                axis.enable = oid
                oid += 1
            axis.endstop = None
            if settings.endstop is not None:
                axis.endstop = oid
                oid += 1
        commands.append(("allocate_oids", {"count": oid}))
        for axis in self.axes:
            settings = axis.settings
            if settings is None:
                continue
            pulse = -(-settings.step_pulse_ns * self._freq // 1_000_000_000)
            commands.append(
                (
                    "config_stepper",
                    {
                        "oid": axis.feed.oid,
                        "step_pin": pins[settings.step_pin],
                        "dir_pin": pins[settings.dir_pin],
                        "invert_step": int(settings.invert_step),
                        "step_pulse_ticks": pulse,
                    },
                )
            )
            commands.append(("config_trsync", {"oid": axis.feed.trsync}))
            if settings.endstop is not None and axis.endstop is not None:
                commands.append(
                    (
                        "config_endstop",
                        {
                            "oid": axis.endstop,
                            "pin": pins[settings.endstop.pin],
                            "pull_up": settings.endstop.pull,
                        },
                    )
                )
            if settings.enable_pin is not None and axis.enable is not None:
                on = 0 if settings.invert_enable else 1
                commands.append(
                    (
                        "config_digital_out",
                        {
                            "oid": axis.enable,
                            "pin": pins[settings.enable_pin],
                            "value": on,
                            "default_value": on ^ 1,
                            "max_duration": 0,
                        },
                    )
                )
        return commands

    def _config_crc(self, dictionary: Dictionary) -> int:
        text = "\n".join(
            name + "".join(f" {k}={v}" for k, v in sorted(values.items()))
            for name, values in self._config_commands(dictionary)
        )
        return zlib.crc32(text.encode()) & 0xFFFFFFFF

    def _configure(self, deadline: int) -> None:
        link = self.link
        assert link.dictionary is not None
        for name, values in self._config_commands(link.dictionary):
            link.send(name, **values)
        link.send("finalize_config", crc=self._crc)
        self._config = None
        link.send("get_config")
        link.request_until(lambda: self._config is not None, deadline)
        reply = self._config
        assert reply is not None
        if link.shutdown is not None:
            raise RobotError(f"the MCU shut down while being configured: {link.shutdown}")
        if not reply.int("is_config"):
            raise RobotError("the MCU did not take the configuration")
        self.reconfigured += 1
        log.info("klipper: MCU configured (%d moves in its queue)", reply.int("move_count"))

    def _settle_axes(self, deadline: int) -> None:
        """Nothing left moving from an earlier session; positions read."""
        for axis in self.axes:
            axis.new_link()
        self.link.request_until(
            lambda: all(
                a.position is not None and (a.endstop is None or a.switch_pin is not None)
                for a in self.axes
                if a.wired
            ),
            deadline,
        )
        for axis in self.axes:
            if axis.position is not None:
                axis.base_pos = axis.position
            if axis.settings is not None and axis.settings.endstop is not None:
                log.info(
                    "klipper: motor %d's switch on %s reads %s",
                    axis.motor.value,
                    axis.settings.endstop.pin,
                    "pressed" if axis.pressed else "released",
                )

    def _restart_firmware(self) -> None:
        link = self.link
        dictionary = link.dictionary
        assert dictionary is not None
        self.restarts += 1
        if dictionary.has("config_reset"):
            link.send("config_reset")
        elif dictionary.has("reset"):
            link.send("reset")
        else:
            raise RobotError("the MCU is shut down and has no reset command: power-cycle it")
        with contextlib.suppress(PortLost, RobotError):
            for _ in range(5):
                link.pump()
        link.close()
        link.clock.wait(None, RESTART_PAUSE_NS)


__all__ = ["Connector"]
