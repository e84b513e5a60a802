"""Wrapping-counter arithmetic the lifecycle rules of docs/PROTOCOL.md section 5 rely on.

Board and host times are u32 microseconds of each side's own clock and wrap every 71.6 min;
host_cycle is a u16. Differences are taken modulo the counter width and read as signed.
"""

from __future__ import annotations


def diff_u32(later: int, earlier: int) -> int:
    """later - earlier for u32 timestamps, in -2^31 .. 2^31 - 1."""
    d = (later - earlier) & 0xFFFF_FFFF
    return d - (1 << 32) if d >= 1 << 31 else d


def is_newer_u16(cycle: int, last: int) -> bool:
    """True if host_cycle `cycle` is 1..32767 ahead of `last` (a fresh command)."""
    return 0 < ((cycle - last) & 0xFFFF) < 0x8000


def time_sync(t1_host_us: int, t2_board_rx_us: int, t3_board_tx_us: int, t4_host_us: int) -> tuple[int, float]:
    """(round-trip time, board clock minus host clock), microseconds, from one ping exchange."""
    rtt = diff_u32(t4_host_us, t1_host_us) - diff_u32(t3_board_tx_us, t2_board_rx_us)
    offset = (diff_u32(t2_board_rx_us, t1_host_us) + diff_u32(t3_board_tx_us, t4_host_us)) / 2
    return rtt, offset


class Unwrapper:
    """u32 readings of one clock -> a growing int, starting at `origin` for the first reading, each
    reading taken as the one within 2^31 us of the newest (`diff_u32`)."""

    def __init__(self, origin: int = 0) -> None:
        self._origin = origin
        self._last_u32: int | None = None
        self._last = origin

    @property
    def started(self) -> bool:
        return self._last_u32 is not None

    @property
    def last(self) -> int:
        """The newest value (the origin before any reading)."""
        return self._last

    def newest(self, reading_u32: int) -> int:
        """Take a reading that may be the clock's new newest value; returns its unwrapped value.
        A reading behind the newest (a message sent earlier, delivered later) is unwrapped
        relative to it and does not move it back."""
        value = self.relative(reading_u32)
        if value > self._last or self._last_u32 is None:
            self._last, self._last_u32 = value, reading_u32 & 0xFFFF_FFFF
        return value

    def relative(self, reading_u32: int) -> int:
        """The unwrapped value of a reading near the newest one, without taking it as newest
        (an obstacle's measurement time, which lies in the past)."""
        if self._last_u32 is None:
            return self._origin
        return self._last + diff_u32(reading_u32, self._last_u32)
