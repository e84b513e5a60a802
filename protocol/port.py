"""One link endpoint, pure: messages out as bytes or CAN frames, bytes or CAN frames in as
`Received` messages, with the counters both sides report. No I/O and no clock: every call that
depends on time takes the caller's u32 microsecond clock (`now_us`, wrapping, protocol.clock).

Both the board firmware and the host use it, over any transport:

    port = SerialPort(spec.BOARD)            # or CanPort(spec.BOARD)
    for unit in port.encode(message):        # serial: one frame (bytes); CAN: (id, data) per fragment
        transport.send(unit)
    received = port.feed(unit, now_us)       # serial: any chunk of bytes; CAN: one (id, data) frame
    received += port.poll(now_us)            # call when idle too: the idle-line and CAN timeouts
    port.counters()                          # LinkCounters, the fields of LINK_STATUS

Rules (docs/PROTOCOL.md 2.1 and 7): a serial frame left unfinished for IDLE_FLUSH_US of idle line
is dropped and counted `truncated` (checked at every feed, before the new bytes, and at every
poll; a receiver that stops reading with bytes still waiting calls `mark_busy`); a CAN message left unfinished for more than CAN_REASSEMBLY_TIMEOUT_MS is dropped and
counted `timeout` (checked at every feed and poll); a CAN frame on one of the port's own node's
identifiers (an echo of its own transmission) is dropped and counted in `own_frames`.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any, Protocol

from protocol import spec
from protocol.can_mapping import ROUTES, CanReassembler, encode_can, fragment_sizes
from protocol.clock import diff_u32
from protocol.framing import Received, StreamDecoder, encode_frame, frame_size
from protocol.sequence import SeqCounter

CanFrame = tuple[int, bytes]
"""(standard 11-bit arbitration id, data). Extended, remote and error frames are passed with id -1."""


class LinkKind(enum.Enum):
    SERIAL = "serial"
    CAN = "can"


@dataclass
class LinkCounters:
    """A receiver's and sender's counters, named as LINK_STATUS names them. Serial-only reasons
    stay 0 on CAN and CAN-only reasons on serial."""

    messages_rx: int = 0
    messages_tx: int = 0
    bad_crc: int = 0
    bad_length: int = 0
    unknown_id: int = 0
    wrong_version: int = 0
    truncated: int = 0
    incomplete: int = 0
    timeout: int = 0
    seq_lost: int = 0
    seq_duplicate: int = 0
    seq_reordered: int = 0
    seq_resync: int = 0


class Port(Protocol):
    kind: LinkKind
    node: str

    def tx_size(self, msg_id: int) -> int:
        """Transmit capacity one message of `msg_id` needs: bytes (serial) or frames (CAN)."""

    def encode(self, message: Any) -> list[Any]:
        """The units to transmit, in order, numbered with this sender's next sequence number."""

    def feed(self, unit: Any, now_us: int) -> list[Received]:
        """Received input (a chunk of bytes, or one CAN frame) at `now_us`."""

    def poll(self, now_us: int) -> list[Received]:
        """Apply the time rules without new input."""

    def reset_rx_sequence(self) -> None:
        """Forget the peer's sequence streams (keep the counters): the peer started a new session."""

    def counters(self) -> LinkCounters: ...


class SerialPort:
    """Serial framing (docs/PROTOCOL.md 2) with the idle-line rule."""

    kind = LinkKind.SERIAL

    def __init__(self, node: str, idle_flush_us: int = spec.LIMIT["IDLE_FLUSH_US"]) -> None:
        if node not in spec.NODES:
            raise ValueError(f"node {node!r} is not one of {spec.NODES}")
        self.node = node
        self.idle_flush_us = idle_flush_us
        self.decoder = StreamDecoder()
        self._seq = SeqCounter()
        self._messages_tx = 0
        self._last_rx_us: int | None = None

    def tx_size(self, msg_id: int) -> int:
        return frame_size(spec.BY_ID[msg_id])

    def encode(self, message: Any) -> list[bytes]:
        frame = encode_frame(message, self._seq.next(message.ID))
        self._messages_tx += 1
        return [frame]

    def feed(self, unit: bytes | bytearray | memoryview, now_us: int) -> list[Received]:
        out = self.poll(now_us)  # an idle gap before these bytes ends the unfinished frame first
        if unit:
            out += self.decoder.feed(unit)
            self._last_rx_us = now_us
        return out

    def mark_busy(self, now_us: int) -> None:
        """Bytes are still waiting unread at `now_us` (a receiver that reads a bounded amount
        per call stopped early): the line was not idle, so the idle time restarts here."""
        self._last_rx_us = now_us

    def pause(self, from_us: int, to_us: int) -> None:
        """The receiver did not listen from `from_us` to `to_us` (a process computing between its
        reads): that time is not idle line, so the idle time since the last byte moves on by it."""
        if self._last_rx_us is not None:
            self._last_rx_us = (self._last_rx_us + max(diff_u32(to_us, from_us), 0)) & 0xFFFF_FFFF

    def poll(self, now_us: int) -> list[Received]:
        if (self.decoder.pending and self._last_rx_us is not None
                and diff_u32(now_us, self._last_rx_us) >= self.idle_flush_us):
            return self.decoder.flush()
        return []

    def reset_rx_sequence(self) -> None:
        self.decoder.seq.forget_streams()

    def counters(self) -> LinkCounters:
        c, s = self.decoder.counters, self.decoder.seq
        return LinkCounters(
            messages_rx=c.frames_ok, messages_tx=self._messages_tx, bad_crc=c.bad_crc,
            bad_length=c.bad_length, unknown_id=c.unknown_id, wrong_version=c.wrong_version,
            truncated=c.truncated, seq_lost=s.lost, seq_duplicate=s.duplicate,
            seq_reordered=s.reordered, seq_resync=s.resync,
        )


class CanPort:
    """CAN mapping (docs/PROTOCOL.md 7): fragments out, reassembly in, own echoes dropped."""

    kind = LinkKind.CAN

    def __init__(self, node: str,
                 reassembly_timeout_us: int = spec.LIMIT["CAN_REASSEMBLY_TIMEOUT_MS"] * 1000) -> None:
        if node not in spec.NODES:
            raise ValueError(f"node {node!r} is not one of {spec.NODES}")
        self.node = node
        self.reassembler = CanReassembler(timeout_us=reassembly_timeout_us)
        self.own_frames = 0
        self._seq = SeqCounter()
        self._messages_tx = 0

    def tx_size(self, msg_id: int) -> int:
        return len(fragment_sizes(spec.BY_ID[msg_id]))

    def encode(self, message: Any) -> list[CanFrame]:
        frames = encode_can(message, self._seq.next(message.ID), self.node)
        self._messages_tx += 1
        return frames

    def feed(self, unit: CanFrame, now_us: int) -> list[Received]:
        arbitration_id, data = unit
        route = ROUTES.get(arbitration_id)
        if route is not None and route.sender == self.node:
            self.own_frames += 1
            self.reassembler.expire(now_us)
            return []
        return self.reassembler.feed(arbitration_id, data, now_us)

    def poll(self, now_us: int) -> list[Received]:
        self.reassembler.expire(now_us)
        return []

    def reset_rx_sequence(self) -> None:
        self.reassembler.seq.forget_streams()

    def counters(self) -> LinkCounters:
        c, s = self.reassembler.counters, self.reassembler.seq
        return LinkCounters(
            messages_rx=c.messages_ok, messages_tx=self._messages_tx, bad_length=c.bad_length,
            unknown_id=c.unknown_id, incomplete=c.incomplete, timeout=c.timeout, seq_lost=s.lost,
            seq_duplicate=s.duplicate, seq_reordered=s.reordered, seq_resync=s.resync,
        )


def make_port(kind: LinkKind, node: str) -> SerialPort | CanPort:
    """The port of `kind` for `node`, with the spec's timeouts."""
    return SerialPort(node) if kind is LinkKind.SERIAL else CanPort(node)
