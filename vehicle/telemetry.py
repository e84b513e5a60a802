"""What a board reports each control period, as typed data shared by host and emulator.

The host's Board backends (in-process, serial, CAN) all produce this; the wire protocol's
fixed-point messages decode into it at the transport edge.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vehicle.obstacles import ObstacleSnapshot


@dataclass(frozen=True)
class BoardState:
    time_s: float                 # board time of this measurement (lockstep: simulated time)
    x: np.ndarray                 # [eta; nu] (12,), NED / FRD
    obstacles: ObstacleSnapshot   # as relayed from the positioning system
