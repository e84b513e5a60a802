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
