"""The emulated board's hardware: firmware_stub.Hal over simulated time.

What a real board's peripherals do, the emulator core (emulator/core.py) does here: it sets the
clock before every tick, puts received bytes, CAN frames and sensor samples in the receive queues
with the simulated time at which each arrives (a queue gives out only what has arrived by now),
and takes what the firmware transmits and drives through two sinks. Nothing here reads a clock
or touches a file: the firmware's HAL is the only door, and this side of it is pure as well.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from typing import Any, Generic, TypeVar

from firmware_stub import BoardConfig, ImuSample, ObstacleFix, PoseFix

U32 = 0xFFFF_FFFF
UART_TX_FREE_IDEAL = 4096
"""Transmit space without a line model: a frame always fits (the line never backs up)."""
CAN_TX_QUEUE = 64
"""Transmit queue entries of the emulated CAN controller (bxCAN's 3 mailboxes plus a software queue)."""

T = TypeVar("T")


class ArrivalQueue(Generic[T]):
    """Items in arrival order, each with the simulated time it arrives; `pop(now)` gives the oldest
    that has arrived. Every source is first in, first out (its latency is constant), so arrival
    times never decrease and a deque is enough (`put` refuses an item that would jump the queue)."""

    def __init__(self) -> None:
        self._items: deque[tuple[int, T]] = deque()

    def put(self, arrival_us: int, item: T) -> None:
        if self._items and arrival_us < self._items[-1][0]:
            raise ValueError(f"arrival at {arrival_us} us before the queue's last, {self._items[-1][0]} us")
        self._items.append((arrival_us, item))

    def pop(self, now_us: int) -> T | None:
        if self._items and self._items[0][0] <= now_us:
            return self._items.popleft()[1]
        return None

    def next_arrival_us(self) -> int | None:
        """When the oldest item arrives (None: empty)."""
        return self._items[0][0] if self._items else None

    def clear(self) -> None:
        self._items.clear()

    def __len__(self) -> int:
        return len(self._items)


class EmulatedHal:
    """firmware_stub.Hal for the emulator. `now_us` is simulated time (set by the core); the
    board clock is that plus `clock_start_us`, modulo 2^32."""

    def __init__(self, config: BoardConfig, clock_start_us: int,
                 transmit: Callable[[object, int], None], drive_pwm: Callable[[tuple[int, ...], int], None],
                 uart_tx_free: Callable[[int], int] | None = None, positioning: Any = None) -> None:
        """`positioning`: the positioning UART's other end (emulator/positioning_link.py
        PositioningLink: its `board_rx` queue, `board_transmit`, `board_tx_free`); without it
        nothing is connected there (what the board writes is lost, as on an open line)."""
        self._config = config
        self.clock_start_us = clock_start_us
        self.now_us = 0
        self._transmit = transmit
        self._drive_pwm = drive_pwm
        self._uart_tx_free = uart_tx_free
        self.uart_rx: ArrivalQueue[bytes] = ArrivalQueue()
        self._uart_partial = b""  # the part of a received chunk a bounded read left behind
        self.can_rx: ArrivalQueue[tuple[int, bytes]] = ArrivalQueue()
        self.imu: ArrivalQueue[ImuSample] = ArrivalQueue()
        self.poses: ArrivalQueue[PoseFix] = ArrivalQueue()
        self.obstacle_fixes: ArrivalQueue[ObstacleFix] = ArrivalQueue()
        self._positioning = positioning
        self.pos_uart_rx: ArrivalQueue[bytes] = positioning.board_rx if positioning is not None else ArrivalQueue()
        self._pos_partial = b""

    def discard_partial(self) -> None:
        """A reset empties the UARTs' receive buffers, the parts a bounded read left too."""
        self._uart_partial = self._pos_partial = b""

    def board_time(self, sim_us: int) -> int:
        return (self.clock_start_us + sim_us) & U32

    # --- firmware_stub.Hal

    def micros(self) -> int:
        return self.board_time(self.now_us)

    def uart_read(self, max_bytes: int) -> bytes:
        data, self._uart_partial = self._read(self.uart_rx, self._uart_partial, max_bytes)
        return data

    def _read(self, queue: ArrivalQueue[bytes], partial: bytes, max_bytes: int) -> tuple[bytes, bytes]:
        """(up to max_bytes that have arrived, what is left of the last chunk)."""
        data = partial
        while len(data) < max_bytes:
            chunk = queue.pop(self.now_us)
            if chunk is None:
                break
            data += chunk
        return data[:max_bytes], data[max_bytes:]

    def uart_tx_free(self) -> int:
        return UART_TX_FREE_IDEAL if self._uart_tx_free is None else self._uart_tx_free(self.now_us)

    def uart_write(self, data: bytes) -> None:
        self._transmit(bytes(data), self.now_us)

    def can_read(self) -> tuple[int, bytes] | None:
        return self.can_rx.pop(self.now_us)

    def can_tx_free(self) -> int:
        return CAN_TX_QUEUE

    def can_write(self, can_id: int, data: bytes) -> None:
        self._transmit((can_id, bytes(data)), self.now_us)

    def pos_uart_read(self, max_bytes: int) -> bytes:
        data, self._pos_partial = self._read(self.pos_uart_rx, self._pos_partial, max_bytes)
        return data

    def pos_uart_tx_free(self) -> int:
        return UART_TX_FREE_IDEAL if self._positioning is None else self._positioning.board_tx_free(self.now_us)

    def pos_uart_write(self, data: bytes) -> None:
        if self._positioning is not None:
            self._positioning.board_transmit(bytes(data), self.now_us)

    def pwm_write(self, pulses_us: tuple[int, ...]) -> None:
        self._drive_pwm(tuple(pulses_us), self.now_us)

    def imu_read(self) -> ImuSample | None:
        return self.imu.pop(self.now_us)

    def pose_read(self) -> PoseFix | None:
        return self.poses.pop(self.now_us)

    def obstacle_read(self) -> ObstacleFix | None:
        return self.obstacle_fixes.pop(self.now_us)

    def config_load(self) -> BoardConfig:
        return self._config
