"""``robot = "avr"``: halfstep's own AVR firmware times the half-steps (docs/firmware.md).

How this works. The board speaks Klipper's framing (blocks, VLQ, sequence
numbers and acks, identify with a data dictionary), so the link is the
Klipper driver's: its codec, transport and clock sync, imported. ``open``
opens the port, downloads the dictionary (the firmware's commands and
limits), resets the board (``reinit``), reads its 64-bit clock and sets the
coils' idle time and the dead man. From then on:

- A run becomes ``queue_run`` chunks (first tick, interval in ticks, count,
  add, direction), sent as its steps come within ``queue_ns``, the motor
  whose next step is soonest first, a chunk at a time; ``chunks.py``
  (``ChunkFitter``) fits each chunk, a ramped run's too (``run.motion``,
  by ``engine.ramp_fit.queue_steps``; no step late, none more than
  ``ramp_error_ns`` early nor more than half its interval): a ramp is a
  few dozen chunks (its first and last steps, far apart, one each).
  At most the board's ``QUEUE_DEPTH`` chunks a motor wait on the board.
- A run ends (``RunDone``) at its last step's time: its steps are on the
  board, whose timer makes them.
- A cut whose steps past it are not sent yet only lowers what is sent. If
  they are on the board, ``stop_at`` (the motor's step counter) stops the
  motor exactly after the last step kept, or at once if it is past; the
  board's ``motor_stopped`` then says how many steps each run made. The
  board ends only the runs queued before the ``stop_at``: the runs planned
  after the cut (a slow-down, the next instruction) are sent at once,
  counted from the cut's counter, and shifted if the stop came late; only
  a run after it already on the board makes them wait for the answer, then
  all are sent again.
- ``Halt`` is ``stop_all``; ``halt()`` waits for its answer (one second at
  most, then it trusts the plan, and says so in the log).
- Every stop carries a tag its answer repeats: only the answer to the stop
  that ended a run ends it, with the motor's step counter then. A
  ``motor_status`` (a run finished) sent before the stop came, or an older
  stop's answer, is steps short of what the motor made before it stopped.
- ``get_clock`` every ``SYNC_NS`` keeps the clocks in step and feeds the
  board's dead man: if the host goes quiet, the board stops every motor.
- A homing run (``RunStarted.to_switch``, a motor with a switch) goes out
  as chunks flagged ``RUN_HOME`` (its first also ``RUN_HOME_START``, its
  last ``RUN_HOME_END``): the board makes each step only while the switch
  reads released. Such a run ends on the board's word only: its
  ``motor_at_switch`` (the step counter at the switch: ``at_switch``, the
  runs sent after it shifted by the steps it did not make), or its last
  chunk finished (the switch read once more after the last step: not
  found). A cut or a stop ends it as any run.

Faults (``RobotError``): the board refused a run (queue full, too fast, too
late) or its dead man fired, the port closed, or the board stopped
answering. ``reinit`` (``R!!``) resets the board and clears them.
"""

from __future__ import annotations

import contextlib
import logging
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from halfstep.config.avr import AvrSettings
from halfstep.engine.plan import Halt, PlanChange, RunCut, RunDone, RunStarted
from halfstep.protocol.model import MOTORS, Motor
from halfstep.robots.avr.chunks import ChunkFitter, RunState
from halfstep.robots.base import RobotError
from halfstep.robots.klipper.codec import Message

log = logging.getLogger(__name__)

MS = 1_000_000
U32 = 1 << 32
SYNC_NS = 100 * MS  # a get_clock this often while the board is connected
SERVICE_NS = 5 * MS  # polls this often while runs are out: refills, answers
STOP_WAIT_S = 1.0  # halt() waits this long (wall clock) for the board's counts
CHUNK_MAX = 65535
# queue_run's flags (firmware/avr/motors.h).
RUN_DIR = 1
RUN_HOME = 2
RUN_HOME_END = 4
RUN_HOME_START = 8
FAULTS = {
    1: "a run queue was full",
    2: "its dead man fired (the host was silent)",
    3: "a run it cannot make (no such motor, or a step too soon after the last)",
    4: "a run whose first step was already past when it came (the host fell behind)",
}


@dataclass(slots=True)
class _Axis:
    motor: Motor
    wired: bool = True
    runs: deque[RunState] = field(default_factory=deque)
    counter: int = 0  # the board's step counter once every chunk sent is made
    chunks: int = 0  # chunks sent since the last stop
    done: int = 0  # chunks the board has finished since then
    done_mod: int = 0  # the board's own count of finished runs, mod 256
    stopping: list[RunState] | None = None  # runs that end with the stop's answer
    # A stop_at's counter, when the runs after it are sent before its answer
    # (the board ends only the runs queued before the stop); None: they wait.
    stop_counter: int | None = None
    stop_tag: int | None = None  # the tag of the stop whose answer ends them


class AvrRobot(ChunkFitter):
    """The plan interface over the halfstep AVR firmware."""

    name = "avr"

    def __init__(self, settings: AvrSettings, clock_ns: Callable[[], int] | None = None) -> None:
        super().__init__(settings, clock_ns)
        self.lead_ns = settings.lead_ns
        self.reinit_timeout_ns = settings.connect_timeout_ns
        self._axes = {motor: _Axis(motor) for motor in MOTORS}
        self._next_sync_ns = 0
        self._clock_sent_ns: int | None = None
        # Each stop_all and stop_at carries a tag (1..255) the board's answer
        # repeats: a motor's counts end its runs only in the answer to the
        # stop that ended them, never in a motor_status or an older stop's
        # answer sent before the stop came (those are steps short).
        self._tag = 0

    # -- facts ------------------------------------------------------------------

    @property
    def max_step_rate(self) -> int:
        wired = sum(axis.wired for axis in self._axes.values())
        return max(1, wired * self._sync.freq // self.min_interval)

    def tick_at(self, host_ns: int) -> float:
        """The board's clock at host time ``host_ns``, in ticks (its 64-bit count)."""
        return self._sync.tick_at(host_ns)

    def ns_at(self, tick: float) -> int:
        """The host time at which the board's clock reads ``tick``."""
        return self._sync.ns_at(tick)

    def fds(self) -> Sequence[int]:
        return [] if self._fd is None else [self._fd]

    # -- the life cycle ---------------------------------------------------------

    def open(self) -> None:
        self._connect()

    def reinit(self) -> None:
        if self._fd is None or self.reports.fault == "port":
            self._connect()
            return
        # A stop still out (a planned Halt just before R!!) is waited for, as
        # halt() does: its answer has the counts; the plan's guess may be a
        # step short of what the board made before the stop came. With
        # nothing to count, the reinit itself stops every motor.
        if any(axis.runs or axis.stopping is not None for axis in self._axes.values()):
            self.reports.extend(self.halt())
        self._answers.clear()
        self._send("reinit")
        if not self._wait(lambda: self._answered("reinit_done"), 2.0):
            self._connect()  # it does not answer: start over
            return
        # The board's step counters and run counts are back to 0: so are the
        # host's (a run's first step would be counted from the old ones).
        self._reset_motion()
        self._configure()
        self.reports.clear()

    def halt(self) -> list[RunDone]:
        done = self.reports.take()
        if not any(axis.runs or axis.stopping is not None for axis in self._axes.values()):
            with contextlib.suppress(RobotError, OSError):
                # Nothing to count: no answer to wait for (no axis takes it).
                self._send("stop_all", tag=self._next_tag())
                self._write(self._now)
            return done
        answered = False
        try:
            self._stop_all()
            answered = self._wait(
                lambda: all(a.stopping is None for a in self._axes.values()), STOP_WAIT_S
            )
        except (RobotError, OSError):
            pass  # the plan says what was made
        if not answered:
            log.warning("avr: the board did not answer stop_all: the plan's counts are reported")
        self.reports.extend(self._end_everything_by_plan())
        return done + self.reports.take()

    # -- the plan ---------------------------------------------------------------

    def execute(self, changes: Sequence[PlanChange], now_ns: int) -> list[RunDone]:
        now = self._advance(now_ns)
        self.reports.check()
        for change in changes:
            if isinstance(change, RunStarted):
                run = change.run
                homing = change.to_switch and self.settings.switch(run.motor) is not None
                self._axes[run.motor].runs.append(RunState(run, run.count, to_switch=homing))
            elif isinstance(change, RunCut):
                self._cut(change, now)
            elif isinstance(change, Halt):
                self._stop_all()
        self._turn(now)
        return self.reports.take()

    def poll(self, now_ns: int) -> list[RunDone]:
        now = self._advance(now_ns)
        self.reports.check()
        self._turn(now)
        return self.reports.take()

    def next_wake_ns(self) -> int | None:
        wakes = []
        busy = False
        for axis in self._axes.values():
            if axis.stopping is not None:
                wakes.append(self._now + MS // 5)  # the board's answer is coming
                busy = True
                if axis.stop_counter is None:
                    continue  # what follows waits for it
            if not axis.runs:
                continue
            busy = True
            head = axis.runs[0]
            if head.count is not None and head.sent >= head.count:
                end = head.end_ns()
                assert end is not None
                if head.to_switch:
                    # the board's word ends it: a run's interval after its last
                    # step (its switch read), and answers while it is out
                    end = max(end + head.run.interval_ns, self._now + MS // 5)
                wakes.append(end)
            for rs in axis.runs:
                if rs.count is None or rs.sent < rs.count:
                    if axis.chunks - axis.done < self.queue_depth:
                        wakes.append(self._refill_ns(rs))
                    break  # else the board's answers (a run done) make room
        if busy:
            wakes.append(self._now + SERVICE_NS)
            wakes.append(self._next_sync_ns)
            timeout = self._transport.next_timeout_ns()
            if timeout is not None:
                wakes.append(timeout)
        return min(wakes) if wakes else None

    def _turn(self, now: int) -> None:
        self._read(now)
        self.reports.check()  # a fault just read is said now (halt() reports the runs)
        self._service(now)
        self._write(now)

    def _cut(self, cut: RunCut, now: int) -> None:
        axis = self._axes[cut.motor]
        index = next((i for i, rs in enumerate(axis.runs) if rs.run.run_id == cut.run_id), None)
        if index is None:
            return  # over already
        rs = axis.runs[index]
        keep = cut.count if rs.count is None else min(cut.count, rs.count)
        if not axis.wired:
            rs.count = max(keep, rs.run.steps_until(now) if rs.run.first_ns <= now else 0)
            return
        if rs.sent <= keep or rs.start is None:
            rs.count = keep
            if rs.sent >= keep and index == 0 and keep == 0:
                axis.runs.popleft()
                self.reports.add(rs.done(0))
            return
        # Steps past the cut are on the board: it stops the motor there.
        rs.count = keep
        if axis.stopping is None:
            axis.stopping = []
            later_sent = any(later.sent for later in list(axis.runs)[index + 1 :])
            # The board ends the runs queued before the stop_at and goes on
            # with those after it: what follows the cut (a slow-down, the next
            # instruction) is sent at once, counted from the cut's counter;
            # a run after it already on the board waits for the answer.
            axis.stop_counter = None if later_sent else (rs.start + keep) % U32
        else:
            axis.stop_counter = None  # a stop on a stop: what follows waits for the answer
        axis.stopping += [axis.runs.popleft() for _ in range(index + 1)]
        axis.stop_tag = self._next_tag()
        if axis.stop_counter is not None:
            axis.counter = axis.stop_counter
        self._send(
            "stop_at", motor=axis.motor.value, steps=(rs.start + keep) % U32, tag=axis.stop_tag
        )

    def _next_tag(self) -> int:
        self._tag = self._tag % 255 + 1
        return self._tag

    def _stop_all(self) -> None:
        tag = self._next_tag()
        for axis in self._axes.values():
            if not axis.wired:
                axis.stopping = list(axis.runs)
                axis.runs.clear()
                continue
            # A stop_at still out is overtaken: this answer has the counts.
            axis.stopping = (axis.stopping or []) + list(axis.runs)
            axis.stop_tag = tag
            axis.stop_counter = None
            axis.runs.clear()
        if self._fd is not None:
            self._send("stop_all", tag=tag)
            self._write(self._now)
        for axis in self._axes.values():
            if not axis.wired and axis.stopping is not None:
                self.reports.extend(
                    rs.done(self._due(rs, self._now, wired=False)) for rs in axis.stopping
                )
                axis.stopping = None

    # -- sending runs -------------------------------------------------------------

    def _service(self, now: int) -> None:
        sending = []
        for axis in self._axes.values():
            while axis.runs and axis.stopping is None:
                head = axis.runs[0]
                end = head.end_ns()
                if end is None or now < end or (axis.wired and head.sent < (head.count or 0)):
                    break
                if head.to_switch and axis.wired and not self._home_run_over(axis, head):
                    break  # the board says when: at the switch, or its last chunk done
                axis.runs.popleft()
                self.reports.add(head.done(head.count or 0))
            waiting = axis.stopping is not None and axis.stop_counter is None
            if axis.wired and axis.runs and not waiting:
                sending.append(axis)
        # The motor whose next step is soonest first, one chunk at a time: a
        # chunk takes the wire about 0.15 ms at 1 Mbaud, 0.7 ms at 250000,
        # and a ramp starts with a chunk a step.
        while sending:
            axis = min(sending, key=self._next_unsent_ns)
            if not self._send_chunk(axis, now):
                sending.remove(axis)
        if now >= self._next_sync_ns and self._fd is not None:  # after the runs: they hurry
            self._next_sync_ns = now + SYNC_NS
            self._clock_sent_ns = now
            self._send("get_clock")

    @staticmethod
    def _home_run_over(axis: _Axis, rs: RunState) -> bool:
        """A homing run with all its steps sent: whether the board finished them
        without the switch (its last chunk done, the switch read after it)."""
        return rs.last_chunk is None or axis.done >= rs.last_chunk

    @staticmethod
    def _run_flags(rs: RunState, n: int) -> int:
        """queue_run's flags for the chunk of ``n`` steps from ``rs.sent``."""
        flags = RUN_DIR if rs.run.direction > 0 else 0
        if rs.to_switch:
            flags |= RUN_HOME | (RUN_HOME_START if rs.sent == 0 else 0)
            if rs.count is not None and rs.sent + n >= rs.count:
                flags |= RUN_HOME_END
        return flags

    @staticmethod
    def _next_unsent_ns(axis: _Axis) -> int:
        for rs in axis.runs:
            if rs.count is None or rs.sent < rs.count:
                return rs.run.step_ns(rs.sent + 1)
        return 1 << 62

    def _refill_ns(self, rs: RunState) -> int:
        """When the run's next chunk is due to be sent."""
        if rs.sent == 0:
            return rs.run.step_ns(1) - self.settings.queue_ns
        # Half the queue's time still on the board: chunks stay long.
        return rs.run.step_ns(rs.sent) - self.settings.queue_ns // 2

    def _send_chunk(self, axis: _Axis, now: int) -> bool:
        """Send the axis's next chunk if it is due; ``False`` when it has none to send now."""
        horizon = now + self.settings.queue_ns
        for rs in axis.runs:
            if rs.count is not None and rs.sent >= rs.count:
                continue
            if axis.chunks - axis.done >= self.queue_depth:
                return False
            k0 = rs.sent + 1
            if rs.run.step_ns(k0) > horizon or self._refill_ns(rs) > now:
                return False
            n = min(rs.run.steps_until(horizon) - rs.sent, CHUNK_MAX)
            if rs.count is not None:
                n = min(n, rs.count - rs.sent)
            if rs.run.motion is None:
                first, interval, n = self._chunk(rs.run, k0, n)
                add = 0
            else:
                first, interval, n, add = self._ramp_chunk(rs, k0, n, now)
            late_ns = now - rs.run.step_ns(k0)
            if late_ns > 0 and axis.chunks == axis.done:
                # Nothing ahead of it on the board: it would refuse it.
                self.reports.fault = fault = (
                    f"the host fell behind: motor {axis.motor.value}'s step was due "
                    f"{late_ns / 1e6:.1f} ms ago"
                )
                raise RobotError(fault)
            if rs.start is None:
                rs.start = axis.counter
            self._send(
                "queue_run",
                motor=axis.motor.value,
                clock=first % U32,
                interval=interval,
                count=n,
                add=add,
                flags=self._run_flags(rs, n),
            )
            rs.sent += n
            axis.counter = (axis.counter + n) % U32
            axis.chunks += 1
            if rs.to_switch:
                rs.last_chunk = axis.chunks
            # A block each: the board takes a run while the next one is
            # on the wire, not after the whole batch has come.
            self._write(now)
            return True
        return False

    # -- the board's answers ----------------------------------------------------------

    def _on_message(self, message: Message, now: int) -> None:
        self._answers.append(message)
        name = message.name
        if name == "clock" and self._clock_sent_ns is not None:
            self._sync.add(self._clock_sent_ns, now, message.int("clock"))
            self._clock_sent_ns = None
        elif name == "fault":
            code = message.int("code")
            self.reports.fault = (
                f"the board stopped every motor: {FAULTS.get(code, f'fault {code}')}"
            )
        elif name in ("motor_status", "motor_stopped"):
            motor = message.int("motor")
            if motor < len(MOTORS):
                axis = self._axes[Motor(motor)]
                tag = message.int("tag") if name == "motor_stopped" else None
                self._on_status(axis, message.int("steps"), message.int("done"), tag)
        elif name == "motor_at_switch":
            motor = message.int("motor")
            if motor < len(MOTORS):
                axis = self._axes[Motor(motor)]
                self._on_status(axis, message.int("steps"), message.int("done"), None)
                self._on_at_switch(axis, message.int("steps"))
        elif name == "stopped":
            tag = message.int("tag")  # 0: a fault stopped them, not a stop of ours
            counts = message.bytes("counts")
            for axis in self._axes.values():
                at = 5 * axis.motor.value
                if axis.wired and at + 5 <= len(counts):
                    steps = int.from_bytes(counts[at : at + 4], "little")
                    self._on_status(axis, steps, counts[at + 4], tag)

    def _on_at_switch(self, axis: _Axis, steps: int) -> None:
        """A homing run stopped at its switch, the motor's step counter then."""
        for rs in axis.stopping or []:
            if rs.to_switch and rs.start is not None:
                rs.at_switch = True  # the stop's answer ends it, with its counts
                return
        index = next(
            (i for i, rs in enumerate(axis.runs) if rs.to_switch and rs.start is not None), None
        )
        if index is None:
            return  # over already (a chunk sent after the switch, dropped by the board)
        rs = axis.runs[index]
        del axis.runs[index]
        made = min(max(_since(rs.start or 0, steps), 0), rs.sent)
        rs.at_switch = True
        self.reports.add(rs.done(made))
        # The runs sent after it were counted from its end: it made fewer.
        short = made - rs.sent
        if short:
            axis.counter = (axis.counter + short) % U32
            if axis.stop_counter is not None:
                axis.stop_counter = (axis.stop_counter + short) % U32
            for later in list(axis.runs)[index:]:
                if later.start is not None:
                    later.start = (later.start + short) % U32

    def _on_status(self, axis: _Axis, steps: int, done: int, tag: int | None) -> None:
        """A motor's counters: its steps since reset, its runs finished (mod 256),
        and the tag of the stop they answer (``None``: a run finished)."""
        finished = (done - axis.done_mod) & 0xFF
        axis.done_mod = done
        axis.done += finished
        if axis.stopping is None or tag is None or tag != axis.stop_tag:
            # A run finished, or counts from before the stop awaited: the runs
            # end at their times (_service), or with the stop's own answer.
            return
        # Stopped: the counter is the truth; every run the stop ended ends by it.
        for rs in axis.stopping:
            made = 0 if rs.start is None else min(max(_since(rs.start, steps), 0), rs.sent)
            self.reports.add(rs.done(made))
        axis.stopping = None
        axis.stop_tag = None
        expected, axis.stop_counter = axis.stop_counter, None
        if expected is not None:
            # The runs after it were sent from the cut's counter; a stop that
            # came late (the motor past the cut) shifts them by what it made.
            late = _since(expected, steps)
            axis.counter = (axis.counter + late) % U32
            for rs in axis.runs:
                if rs.start is not None:
                    rs.start = (rs.start + late) % U32
            return
        axis.counter = steps
        axis.chunks = axis.done = 0
        for rs in axis.runs:  # planned after the stop: sent again, from the counter
            rs.sent = 0
            rs.start = None
            rs.last_chunk = None

    def _end_everything_by_plan(self) -> list[RunDone]:
        """Every run still held ends with the steps its plan says are made by now."""
        done = []
        for axis in self._axes.values():
            for rs in (axis.stopping or []) + list(axis.runs):
                done.append(rs.done(self._due(rs, self._now, axis.wired)))
            axis.stopping = None
            axis.stop_tag = None
            axis.stop_counter = None
            axis.runs.clear()
            axis.chunks = axis.done = 0
        return done

    @staticmethod
    def _due(rs: RunState, now: int, wired: bool) -> int:
        """The steps of ``rs`` its plan has made by ``now`` (on the board: of those sent)."""
        made = rs.run.steps_until(now) if rs.run.first_ns <= now else 0
        if rs.count is not None:
            made = min(made, rs.count)
        return min(made, rs.sent) if wired else made

    # -- the link's hooks ---------------------------------------------------------

    def _reset_motion(self) -> None:
        for axis in self._axes.values():
            axis.wired = axis.motor.value < self.motors
            axis.runs.clear()
            axis.stopping = None
            axis.stop_tag = None
            axis.stop_counter = None
            axis.counter = axis.chunks = axis.done = axis.done_mod = 0

    def _sample_clock(self, now: int) -> None:
        self._clock_sent_ns = now
        self._send("get_clock")

    def _synced(self) -> None:
        self._next_sync_ns = self._now + SYNC_NS


def _since(start: int, steps: int) -> int:
    """Steps made from counter ``start`` to counter ``steps`` (both wrap at 2**32)."""
    delta = (steps - start) % U32
    return delta - U32 if delta >= U32 // 2 else delta


__all__ = ["AvrRobot"]
