"""``halfstep play``: a timed script run on a live server (docs/teach.md).

The script is the one ``simulate`` reads (``<seconds> <command>`` lines),
checked whole before anything is sent. Each line goes out at its time after
the start, on one connection; lines due at the same moment go together (one
at a time unless ``--keep-going``, so nothing is sent past an ``ERR``). Every
reply is printed as ``simulate`` prints it, with the script's time, so a live
run and a simulated one compare line by line; only counters differ, by the
timing of the network and the step clock.

Stopping. A line answered ``ERR`` stops the play (unless ``--keep-going``)
and so does Ctrl-C (or SIGTERM); either way every motor is stopped and the
chain left empty by the client's stop-all, ``C!W!A,N,H,0,1`` (after a Ctrl-C
its emergency stop, which goes behind every line already sent).
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import FrameType
from typing import TextIO

from halfstep.cli.common import (
    EXIT_INTERRUPTED,
    EXIT_INVALID,
    EXIT_OK,
    add_config_option,
    subparser,
)
from halfstep.cli.plot import (
    check_plot_path,
    plot_data,
    readings_of,
    write_plot,
)
from halfstep.cli.send import add_connection_options, connection_options
from halfstep.cli.simulate import ScriptLine, load_script
from halfstep.cli.stopping import stop_after_ctrl_c
from halfstep.client import STOP_ALL, Client, ClientError
from halfstep.config import load_config
from halfstep.engine.session import Session
from halfstep.protocol.arm import NS_PER_S, ArmSpec, format_seconds
from halfstep.protocol.replies import Error, Reply, format_reply

# Stops every motor and is over at once (0 half-steps): the chain is empty after it.
EMPTY_STOP = STOP_ALL

# The longest sleep between two looks at the clock: the progress bar's
# refresh, and how soon a Ctrl-C is seen on systems that retry sleeps.
_SLICE_S = 0.1
_BAR_WIDTH = 24


@dataclass(slots=True)
class PlayResult:
    """What was played: each line sent, when (ns after the start) and its reply."""

    played: list[tuple[ScriptLine, int, Reply]] = field(default_factory=list)
    rejected: bool = False  # some reply was ERR
    stopped_at: ScriptLine | None = None  # the ERR line that stopped the play
    stop_ns: int | None = None  # when the stop was sent, if it was
    interrupted: bool = False

    def record(
        self, line: ScriptLine, sent_ns: int, reply: Reply, out: TextIO, *, keep_going: bool
    ) -> bool:
        """Keep and print one reply (live or dry alike); True when it stops the play."""
        self.played.append((line, sent_ns, reply))
        out.write(f"{format_seconds(line.t_ns)} {format_reply(reply)}\n")
        if not isinstance(reply, Error):
            return False
        self.rejected = True
        if keep_going:
            return False
        self.stopped_at = line
        return True

    def timed(self) -> list[ScriptLine]:
        """The lines played, each at the instant it was sent."""
        commands = [replace(line, t_ns=t_ns) for line, t_ns, _ in self.played]
        if self.stop_ns is not None:
            commands.append(ScriptLine(0, self.stop_ns, EMPTY_STOP))
        return commands

    def replies(self) -> list[Reply]:
        return [reply for _, _, reply in self.played]


# -- the progress bar -----------------------------------------------------------


class Progress:
    """One line on a terminal, redrawn in place: elapsed, lines sent, time left."""

    def __init__(self, stream: TextIO | None, total_ns: int, lines: int) -> None:
        self._stream = stream
        self._total_ns = total_ns
        self._lines = lines
        self._shown = False

    def draw(self, elapsed_ns: int, sent: int) -> None:
        if self._stream is None:
            return
        total = self._total_ns
        done = 1.0 if total == 0 else min(1.0, elapsed_ns / total)
        filled = round(done * _BAR_WIDTH)
        left_ns = max(0, total - elapsed_ns)
        self._stream.write(
            f"\r\x1b[K[{'#' * filled}{'.' * (_BAR_WIDTH - filled)}] "
            f"{elapsed_ns / NS_PER_S:.1f}/{total / NS_PER_S:.1f} s  "
            f"lines {sent}/{self._lines}  {left_ns / NS_PER_S:.1f} s left"
        )
        self._stream.flush()
        self._shown = True

    def clear(self) -> None:
        if self._stream is not None and self._shown:
            self._stream.write("\r\x1b[K")
            self._stream.flush()
            self._shown = False


# -- playing -------------------------------------------------------------------


def _batches(script: Sequence[ScriptLine], start: int, elapsed_ns: int, one: bool) -> int:
    """The end of the batch that starts at ``start``: every line due by ``elapsed_ns``."""
    end = start + 1
    if not one:
        while end < len(script) and script[end].t_ns <= elapsed_ns:
            end += 1
    return end


def play_live(
    script: Sequence[ScriptLine],
    client: Client,
    out: TextIO,
    progress: Progress,
    *,
    keep_going: bool = False,
    clock: Callable[[], int] = time.monotonic_ns,
    sleep: Callable[[float], object] = time.sleep,
    result: PlayResult | None = None,
) -> PlayResult:
    """Send each line at its time and print its reply; see the module.

    ``result`` fills as lines are answered, so a caller that catches a
    ``KeyboardInterrupt`` still knows what was played.
    """
    result = PlayResult() if result is None else result
    start_ns = clock()
    index = 0
    while index < len(script):
        due_ns = script[index].t_ns
        while (elapsed_ns := clock() - start_ns) < due_ns:
            progress.draw(elapsed_ns, index)
            sleep(min(_SLICE_S, (due_ns - elapsed_ns) / NS_PER_S))
        end = _batches(script, index, elapsed_ns, one=not keep_going)
        batch = script[index:end]
        sent_ns = clock() - start_ns
        replies = client.send_many([line.command.encode("latin-1") for line in batch])
        progress.clear()
        for line, reply in zip(batch, replies, strict=True):
            result.record(line, sent_ns, reply, out, keep_going=keep_going)
        out.flush()
        index = end
        if result.stopped_at is not None:
            break
        progress.draw(clock() - start_ns, index)
    if result.stopped_at is not None:
        result.stop_ns = clock() - start_ns
        client.send(EMPTY_STOP, check=False)
    progress.clear()
    return result


def play_dry(
    script: Sequence[ScriptLine],
    arm: ArmSpec,
    out: TextIO,
    *,
    keep_going: bool = False,
    max_step_rate: int | None = None,
) -> PlayResult:
    """The same rules in virtual time: each line applied exactly at its time,
    by the ``Session`` that ``serve`` runs (its step-rate limit included)."""
    session = Session(arm, max_step_rate=max_step_rate, robot=False)
    result = PlayResult()
    for line in script:
        reply = session.answer(line.command, line.t_ns)
        if result.record(line, line.t_ns, reply, out, keep_going=keep_going):
            result.stop_ns = line.t_ns
            session.answer(EMPTY_STOP, line.t_ns)
            break
    out.flush()
    return result


# -- the command ---------------------------------------------------------------

_DESCRIPTION = (
    "Play a timed script (simulate's format) on a running 'halfstep serve': "
    "each line is sent at its time after the start and its reply printed as simulate "
    "prints it."
)


_EPILOG = """\
examples:
  halfstep play examples/pick-and-place.script
  halfstep play --dry-run examples/pick-and-place.script     simulate it instead
  halfstep play --plot live.svg --host 192.168.1.20 moves.script

The script is simulate's: '<seconds> <command>' per line ('halfstep docs
simulate'); 'halfstep check --script' lints it.
Each reply is printed as simulate prints it, '<seconds> <reply>' with the
script's time, so the two outputs compare line by line (only counters
differ, by the live timing). A progress bar shows on a terminal (stderr),
not when stderr is piped.

A reply ERR stops the play (unless --keep-going), and Ctrl-C does too: every
motor is stopped and the chain left empty (a second Ctrl-C leaves at once,
without waiting for the stop's reply).

exit status: 0 when every reply is OK, 1 when any is ERR, 2 when the script,
the configuration or the connection fails (nothing more is sent), 130 on
Ctrl-C or SIGTERM.
"""


def add_parser(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = subparser(commands, "play", _DESCRIPTION, _EPILOG)
    add_connection_options(parser)
    add_config_option(parser)
    parser.add_argument("--keep-going", action="store_true", help="go on after a line answered ERR")
    parser.add_argument(
        "--dry-run",
        action="store_true",
        help="simulate the play in virtual time instead: no server, no waiting",
    )
    parser.add_argument(
        "--plot",
        metavar="FILE",
        help="draw what was played: FILE.svg, FILE.png (matplotlib) or FILE.csv; the live "
        "instants each line was sent, and the I!! replies as dots",
    )
    parser.add_argument(
        "--no-progress", action="store_true", help="no progress bar, even on a terminal"
    )
    parser.add_argument("script", metavar="SCRIPT", help="script file ('-': stdin)")
    parser.set_defaults(handler=run_command)


def _client(args: argparse.Namespace, arm: ArmSpec) -> Client:
    """The connection, from the shared connection options."""
    return Client(args.host, args.port, args.timeout, arm=arm, **connection_options(args))


def _raise_interrupt(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def run_command(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    if args.plot is not None:
        check_plot_path(args.plot)
    script = load_script(None if args.script == "-" else args.script)
    out = sys.stdout
    if args.dry_run:
        rate = config.max_step_rate
        result = play_dry(script, config.arm, out, keep_going=args.keep_going, max_step_rate=rate)
    else:
        result = _play(args, script, config.arm, out)
    if args.plot is not None:
        commands = result.timed()
        replies = result.replies()
        data = plot_data(
            commands,
            config.arm,
            readings=[] if args.dry_run else readings_of(commands, replies),
            replies=None if args.dry_run else replies,
            max_step_rate=config.max_step_rate,
            title=f"{'play --dry-run' if args.dry_run else 'play'} {Path(args.script).name}",
        )
        write_plot(data, args.plot)
    if result.interrupted:
        return EXIT_INTERRUPTED
    if result.stopped_at is not None:
        line = result.stopped_at
        print(
            f"halfstep: {args.script}:{line.number}: answered ERR; play stopped and every "
            "motor with it (--keep-going goes on)",
            file=sys.stderr,
        )
    return EXIT_INVALID if result.rejected else EXIT_OK


def _play(
    args: argparse.Namespace, script: list[ScriptLine], arm: ArmSpec, out: TextIO
) -> PlayResult:
    total_ns = script[-1].t_ns if script else 0
    bar = sys.stderr if sys.stderr.isatty() and not args.no_progress else None
    progress = Progress(bar, total_ns, len(script))
    result = PlayResult()
    previous_term = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        with _client(args, arm) as client:
            try:
                play_live(script, client, out, progress, keep_going=args.keep_going, result=result)
            except ClientError:
                progress.clear()  # the error's one line starts a line of its own
                raise
            except KeyboardInterrupt:
                # A second Ctrl-C (or SIGTERM) during the stop leaves at once.
                progress.clear()
                result.interrupted = True
                stop_after_ctrl_c(client, f" after {len(result.played)} of {len(script)} lines")
    finally:
        signal.signal(signal.SIGTERM, previous_term)
    return result
