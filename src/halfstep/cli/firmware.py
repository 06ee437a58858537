"""``halfstep firmware build|flash``: our AVR firmware for ULN2003 arms (docs/firmware.md)."""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from halfstep.cli.common import EXIT_OK, note, subparser
from halfstep.robots.avr import firmware

_DESCRIPTION = """\
halfstep's own firmware for an Arduino Mega 2560 (six 28BYJ-48 motors on
ULN2003 boards) or an Uno/Nano (three motors): it times every half-step from
a hardware timer, with runs the host queues ahead (robot = "avr").
"""

_EPILOG = """\
examples:
  halfstep firmware build                      the Mega's ELF and HEX in ./halfstep-firmware/
  halfstep firmware build --board uno          an Uno or Nano (ATmega328P, three motors)
  halfstep firmware flash --port /dev/ttyACM0  build, then write it to the Mega
  halfstep firmware flash --port /dev/ttyUSB0 --hex halfstep-firmware/halfstep-atmega2560.hex

Building needs avr-gcc (Debian: sudo apt-get install gcc-avr avr-libc
binutils-avr); flashing needs avrdude (sudo apt-get install avrdude), and
your user in the dialout group. The Mega is written with its bootloader's
settings: avrdude -c wiring -p m2560 -b 115200 -D. Wiring, limits and the
simulator: 'halfstep docs firmware'.
"""


def add_parser(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparser(commands, "firmware", _DESCRIPTION, _EPILOG)
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    boards = ", ".join(
        f"{name} ({b.mcu}, {b.motors} motors)" for name, b in firmware.BOARDS.items()
    )
    # Both actions show the command's own page for --help.
    build, flash = (
        subparser(actions, name, help=summary, description=_DESCRIPTION, epilog=_EPILOG)
        for name, summary in (
            ("build", "compile the firmware with avr-gcc"),
            ("flash", "build (or take --hex) and write it with avrdude"),
        )
    )
    for action in (build, flash):
        action.add_argument(
            "--board",
            choices=sorted(firmware.BOARDS),
            default=firmware.DEFAULT_BOARD,
            help=f"the board: {boards} (default: {firmware.DEFAULT_BOARD})",
        )
        action.add_argument(
            "--baud",
            type=int,
            default=None,
            help="the firmware's serial speed (default 250000; [avr] baud must match)",
        )
    build.add_argument(
        "--out",
        metavar="DIR",
        default="halfstep-firmware",
        help="where the .elf and .hex go (default: ./halfstep-firmware)",
    )
    flash.add_argument(
        "--port",
        required=True,
        metavar="PORT",
        help="the board's serial port, e.g. /dev/ttyACM0 (see ls /dev/serial/by-id/)",
    )
    flash.add_argument(
        "--hex",
        metavar="FILE",
        default=None,
        help="a .hex built before (default: build one now, in a temporary folder)",
    )
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    if args.action == "build":
        elf = firmware.build(Path(args.out), args.board, args.baud).resolve()
        print(elf)
        print(elf.with_suffix(".hex"))
        return EXIT_OK
    if args.hex is not None:
        firmware.flash(Path(args.hex), args.port, args.board)
    else:
        firmware.flash_command(Path("x.hex"), args.port, args.board)  # avrdude first
        with tempfile.TemporaryDirectory(prefix="halfstep-firmware-") as folder:
            elf = firmware.build(Path(folder), args.board, args.baud)
            firmware.flash(elf.with_suffix(".hex"), args.port, args.board)
    note(f"flashed {args.board} on {args.port}")
    return EXIT_OK
