"""The host's only view of the vehicle: a board that reports state and takes thrust commands.

ros2_control's rule: a controller never knows whether the hardware is real, emulated across a
serial line or CAN, or simulated in the same process. Every backend implements `Board`.
Time comes from the board (PX4 lockstep: the simulator's state message carries the time), so
the host never reads a wall clock to decide what time it is.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from vehicle.telemetry import BoardState

__all__ = ["Board", "BoardState"]


class Board(Protocol):
    def read(self) -> BoardState:
        """The next state: one per control period; blocks until it is there."""

    def write(self, thrust_n: np.ndarray) -> None:
        """The thruster forces (N) for this period."""

    def close(self) -> None:
        """Release the link; the board falls back to neutral thrust."""
