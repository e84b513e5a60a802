"""Board time on the host side: u32 board microseconds -> host time (integers that only grow).

Pure: every function takes the host time it needs (docs/PROTOCOL.md 5.5, HOST-TS-1).

- `Unwrapper` (protocol/clock.py, shared with the emulator) turns successive u32 readings of one
  clock into a growing integer: a board that started just before the wrap runs through it
  without a jump.
- `TimeSync` keeps the last `SAMPLES` TIME_SYNC exchanges and the offset (board - host) of the
  one with the smallest round trip: the exchange least delayed by queueing on either side, whose
  midpoint assumption (equal delay both ways) is off by at most half its round trip.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from protocol.clock import diff_u32, time_sync

U32 = 0xFFFF_FFFF
SAMPLES = 8


@dataclass(frozen=True)
class SyncSample:
    rtt_us: int
    offset_us: float     # board clock minus host clock
    at_us: int           # host time of the reply


class TimeSync:
    """HOST-TS-1: the offset of the least-delayed of the last SAMPLES exchanges."""

    def __init__(self, samples: int = SAMPLES) -> None:
        self._samples: deque[SyncSample] = deque(maxlen=samples)
        self.rejected = 0  # replies whose round trip was negative (a corrupt or foreign reply)

    def add(self, t1_host_us: int, t2_board_rx_us: int, t3_board_tx_us: int, t4_host_us: int) -> SyncSample | None:
        """One exchange (u32 times); None when it is impossible (negative round trip)."""
        rtt, offset = time_sync(t1_host_us, t2_board_rx_us, t3_board_tx_us, t4_host_us & U32)
        if rtt < 0:
            self.rejected += 1
            return None
        sample = SyncSample(rtt, offset, t4_host_us)
        self._samples.append(sample)
        return sample

    def forget(self) -> None:
        """A new handshake: the board may have restarted its clock."""
        self._samples.clear()

    @property
    def best(self) -> SyncSample | None:
        return min(self._samples, key=lambda s: s.rtt_us) if self._samples else None

    @property
    def count(self) -> int:
        return len(self._samples)


def board_to_host_us(board_u32: int, offset_us: float, host_now_us: int) -> int:
    """The host time of board time `board_u32`, given offset = board - host: the host u32
    reading `board - offset`, unwrapped next to `host_now_us` (within 35 min of it)."""
    host_u32 = (board_u32 - round(offset_us)) & U32
    return host_now_us + diff_u32(host_u32, host_now_us & U32)
