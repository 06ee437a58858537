"""Reliable delivery of host blocks to a Klipper MCU: sequence, window, retransmit.

How this works (docs/klipper.md, "The wire"). Messages the driver queues are
packed into blocks of at most 59 payload bytes and sent with a 4-bit
sequence number. The MCU acks each good block with an empty block carrying
the sequence number it expects next, and naks a block with the wrong number
by sending the number it still expects. Every block from the MCU carries
that number, so every block is an ack.

- A window of unacked blocks is kept (at most ``MAX_BLOCKS_IN_FLIGHT``
  blocks and the MCU's ``RECEIVE_WINDOW`` bytes); what does not fit waits.
- A block not acked within the retransmit timeout (from the measured round
  trip, as TCP does) is sent again with everything after it; so is the
  window on a nak or a duplicate ack, at most once per round trip.
- Joining an MCU that is already running: its expected sequence number is
  unknown, so the first block is a probe (``identify`` of zero bytes, which
  changes nothing) and the number in its ack or nak (an empty block; a
  message block may be older than the probe) is adopted.

Pure: bytes and times in, bytes out; the driver does the I/O.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from halfstep.robots.klipper.codec import (
    BLOCK_MIN,
    IDENTIFY,
    PAYLOAD_MAX,
    SYNC,
    Block,
    Deframer,
    encode_block,
    encode_message,
)

MS = 1_000_000
# Blocks in flight at most: sequence numbers are 4 bits, so fewer than 16
# must be unacked for an ack to name one block unambiguously.
MAX_BLOCKS_IN_FLIGHT = 12
DEFAULT_RECEIVE_WINDOW = 192  # bytes; the MCU's RECEIVE_WINDOW constant, if it says
MIN_RTO_NS = 2 * MS
MAX_RTO_NS = 400 * MS
INITIAL_RTO_NS = 25 * MS


@dataclass(slots=True)
class _Sent:
    seq: int  # the full (unwrapped) sequence number
    payload: bytes
    block: bytes
    sent_ns: int
    retransmitted: bool = False
    first_ns: int = -1

    def __post_init__(self) -> None:
        if self.first_ns < 0:
            self.first_ns = self.sent_ns


class Transport:
    """The host's side of the block protocol."""

    def __init__(self, receive_window: int = DEFAULT_RECEIVE_WINDOW) -> None:
        self.receive_window = receive_window
        self._deframer = Deframer()
        self._pending: deque[bytes] = deque()  # encoded messages not yet in a block
        self._window: deque[_Sent] = deque()
        self._next_seq = 0
        self._synced = False
        self._probe_sent = False
        self._srtt: float | None = None
        self._rttvar = 0.0
        self._rto = INITIAL_RTO_NS
        self._last_retransmit_ns = -(1 << 62)
        self.last_heard_ns: int | None = None
        # When the newest block the MCU acknowledged was (last) sent: the MCU
        # was running at some instant after it.
        self.acked_sent_ns: int | None = None
        self.retransmits = 0
        self.blocks_sent = 0

    # -- facts ------------------------------------------------------------------

    @property
    def synced(self) -> bool:
        return self._synced

    @property
    def rtt_ns(self) -> int:
        return int(self._srtt) if self._srtt is not None else INITIAL_RTO_NS

    @property
    def rto_ns(self) -> int:
        return self._rto

    @property
    def idle(self) -> bool:
        """Nothing unsent and nothing unacked."""
        return not self._pending and not self._window

    @property
    def errors(self) -> int:
        return self._deframer.errors

    @property
    def can_send(self) -> bool:
        """Messages wait and the window has room for a block now."""
        return (
            bool(self._pending)
            and len(self._window) < MAX_BLOCKS_IN_FLIGHT
            and (
                not self._window
                or sum(len(sent.block) for sent in self._window) + BLOCK_MIN + len(self._pending[0])
                <= self.receive_window
            )
        )

    def oldest_unacked_ns(self) -> int | None:
        return self._window[0].first_ns if self._window else None

    # -- sending ----------------------------------------------------------------------

    def queue(self, message: bytes) -> None:
        self._pending.append(message)

    def output(self, now_ns: int) -> bytes:
        """What to write now: new blocks that fit the window, and retransmits due."""
        out = bytearray()
        if not self._synced:
            if not self._probe_sent:
                self._probe_sent = True
                probe = encode_message(IDENTIFY, offset=0, count=0)
                sent = _Sent(0, probe, encode_block(0, probe), now_ns)
                self._window.append(sent)
                out.append(SYNC)  # ends whatever half block the MCU may hold
                out += sent.block
            elif self._window and now_ns - self._window[0].sent_ns >= self._rto:
                out += self._retransmit(now_ns)
            return bytes(out)
        window = self._window
        if window and now_ns - window[0].sent_ns >= self._rto:
            out += self._retransmit(now_ns)
            self._rto = min(self._rto * 2, MAX_RTO_NS)
        in_flight = sum(len(sent.block) for sent in window)
        while self._pending and len(window) < MAX_BLOCKS_IN_FLIGHT:
            payload = self._take_payload()
            block = encode_block(self._next_seq, payload)
            if window and in_flight + len(block) > self.receive_window:
                self._pending.appendleft(payload)  # whole messages: re-split later
                break
            window.append(_Sent(self._next_seq, payload, block, now_ns))
            self._next_seq += 1
            in_flight += len(block)
            self.blocks_sent += 1
            out += block
        return bytes(out)

    def _take_payload(self) -> bytes:
        payload = bytearray()
        pending = self._pending
        while pending and len(payload) + len(pending[0]) <= PAYLOAD_MAX:
            payload += pending.popleft()
        return bytes(payload)

    def _retransmit(self, now_ns: int) -> bytes:
        self._last_retransmit_ns = now_ns
        out = bytearray()
        for sent in self._window:
            sent.sent_ns = now_ns
            sent.retransmitted = True
            out += sent.block
            self.retransmits += 1
        return bytes(out)

    def next_timeout_ns(self) -> int | None:
        """When ``output`` next has a retransmit to make, if nothing arrives."""
        if not self._window:
            return None
        return self._window[0].sent_ns + self._rto

    # -- receiving ------------------------------------------------------------------------

    def receive(self, data: bytes, now_ns: int) -> tuple[list[bytes], bytes]:
        """Payloads of the MCU's non-empty blocks, and bytes to send at once (retransmits)."""
        payloads = []
        urgent = bytearray()
        for block in self._deframer.feed(data):
            self.last_heard_ns = now_ns
            urgent += self._ack(block, now_ns)
            if block.payload:
                payloads.append(block.payload)
        return payloads, bytes(urgent)

    def _ack(self, block: Block, now_ns: int) -> bytes:
        expected = block.seq
        window = self._window
        if not self._synced:
            # The probe's ack (or nak) names the sequence number the MCU
            # expects. Only an empty block is one: a message block may be
            # older than the probe (a report sent before we opened the port),
            # and its number would be off by one if the probe was taken.
            if block.payload or not self._probe_sent:
                return b""
            self._synced = True
            window.clear()
            self._next_seq = expected
            return b""
        first = window[0].seq if window else self._next_seq
        acked = (expected - first) & 0x0F
        if 0 < acked <= len(window):
            newest = None
            for _ in range(acked):
                newest = window.popleft()
            assert newest is not None
            self.acked_sent_ns = newest.sent_ns
            if not newest.retransmitted:
                self._sample_rtt(now_ns - newest.sent_ns)
            return b""
        if (
            acked == 0
            and window
            and now_ns - self._last_retransmit_ns >= max(self.rtt_ns // 2, MIN_RTO_NS // 4)
        ):
            # A nak, or a repeated ack: the MCU still waits for window[0].
            return self._retransmit(now_ns)
        return b""

    def _sample_rtt(self, rtt_ns: int) -> None:
        if self._srtt is None:
            self._srtt = float(rtt_ns)
            self._rttvar = rtt_ns / 2
        else:
            self._rttvar = 0.75 * self._rttvar + 0.25 * abs(self._srtt - rtt_ns)
            self._srtt = 0.875 * self._srtt + 0.125 * rtt_ns
        rto = int(self._srtt + 4 * self._rttvar)
        self._rto = max(MIN_RTO_NS, min(MAX_RTO_NS, rto))


__all__ = ["MAX_BLOCKS_IN_FLIGHT", "Transport"]
