"""Sequence numbers, acks, naks and retransmits (src/halfstep/robots/klipper/transport.py)."""

from __future__ import annotations

from halfstep.robots.klipper.codec import Deframer, encode_block
from halfstep.robots.klipper.transport import MAX_BLOCKS_IN_FLIGHT, Transport

MS = 1_000_000


def _synced(expected: int = 5) -> Transport:
    transport = Transport()
    transport.output(0)  # the probe
    transport.receive(encode_block(expected, b""), 0)
    assert transport.synced
    return transport


def _seqs(data: bytes) -> list[int]:
    return [block.seq for block in Deframer().feed(data)]


def test_the_probe_adopts_the_mcus_sequence_number() -> None:
    transport = _synced(9)
    transport.queue(b"\x10\x01")
    assert _seqs(transport.output(0)) == [9]


def test_a_message_block_older_than_the_probe_does_not_set_the_number() -> None:
    transport = Transport()
    transport.output(0)
    # A report the MCU sent before it took the probe (its number then was 0)...
    transport.receive(encode_block(0, b"\x40\x01"), 0)
    assert not transport.synced
    # ... and the probe's ack: it took the probe, it expects 1.
    transport.receive(encode_block(1, b""), 0)
    transport.queue(b"\x10")
    assert _seqs(transport.output(0)) == [1]


def test_acks_free_the_window_and_naks_resend_it() -> None:
    transport = _synced(0)
    for index in range(3):
        transport.queue(bytes([0x10 + index]) * 50)  # one block each
    assert _seqs(transport.output(0)) == [0, 1, 2]
    transport.receive(encode_block(1, b""), MS)  # block 0 acked
    assert transport.oldest_unacked_ns() == 0
    _, urgent = transport.receive(encode_block(1, b""), 2 * MS)  # a nak: 1 still expected
    assert _seqs(urgent) == [1, 2]
    transport.receive(encode_block(3, b""), 3 * MS)
    assert transport.idle


def test_a_lost_ack_is_resent_on_timeout_with_backoff() -> None:
    transport = _synced(0)
    transport.queue(b"\x11")
    transport.output(0)
    rto = transport.rto_ns
    assert transport.output(rto - 1) == b""
    assert _seqs(transport.output(rto)) == [0]
    assert transport.rto_ns == 2 * rto
    assert transport.retransmits == 1


def test_the_window_is_bounded() -> None:
    transport = _synced(0)
    transport.receive_window = 10_000
    for _ in range(40):
        transport.queue(b"\x01" * 50)
    assert len(_seqs(transport.output(0))) == MAX_BLOCKS_IN_FLIGHT
    transport.receive(encode_block(4, b""), MS)
    assert _seqs(transport.output(MS)) == [12, 13, 14, 15]  # four more, wrapping at 16


def test_on_a_slow_wire_blocks_are_timed_from_when_they_have_left_it() -> None:
    # 250000 baud: 40 us a byte. Three 55-byte blocks are 6.6 ms on the wire,
    # longer than the shortest timeout: the last is not resent while it is
    # still leaving, and a duplicate ack then (for a copy) sends nothing.
    transport = _synced(0)
    transport.byte_ns = 40_000
    for index in range(3):
        transport.queue(bytes([0x10 + index]) * 50)
    out = transport.output(0)
    assert _seqs(out) == [0, 1, 2]
    on_wire = len(out) * 40_000
    transport.receive(encode_block(1, b""), on_wire // 3 + MS)  # block 0 acked
    _, urgent = transport.receive(encode_block(1, b""), on_wire // 3 + MS + 1)
    assert urgent == b""  # blocks 1 and 2 are still leaving the wire
    assert transport.output(on_wire - 1) == b""
    transport.receive(encode_block(3, b""), on_wire + MS // 2)
    assert transport.idle
    assert transport.retransmits == 0


def test_without_byte_ns_a_block_leaves_at_once() -> None:
    transport = _synced(0)
    for index in range(3):
        transport.queue(bytes([0x10 + index]) * 50)
    transport.output(0)
    transport.receive(encode_block(1, b""), MS)
    _, urgent = transport.receive(encode_block(1, b""), 2 * MS)  # a nak, as before
    assert _seqs(urgent) == [1, 2]
