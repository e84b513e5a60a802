"""The interface board's firmware logic, written the way firmware is written: a `tick(now_us)`
main loop over a small HAL, fixed-depth queues, integer thrust arithmetic, no clock, OS call,
thread or file; it cannot tell an emulated HAL from a real one (docs/FIRMWARE.md).

hal        the HAL protocol: clock, host link (UART or CAN), PWM, sensors, config store
sensors    ImuSample, PoseFix, ObstacleFix: what the HAL delivers
config     BoardConfig (the config store), its checks, FIRMWARE_VERSION
estimator  the state estimate STATE carries: IMU attitude, Kalman position/velocity per axis
thrust     clamp to the per-direction limits and the inverse pulse -> thrust table, in integers
link       the host link over the HAL through protocol.port
positioning MavlinkPositioning: the positioning system's MAVLink 2 on the second UART; HalSamples
firmware   Firmware: handshake, arming, watchdogs, command checks, scheduler, counters

Imports only the standard library, protocol/ and itself (tests/firmware_stub hold this).
"""

from firmware_stub.config import BoardConfig, EstimatorConfig, FIRMWARE_VERSION, config_errors
from firmware_stub.firmware import AppliedCommand, Firmware, FirmwareCounters, Handshake, next_cycle
from firmware_stub.hal import Hal, PositioningSource
from firmware_stub.positioning import HalSamples, MavlinkPositioning, PositioningCounters
from firmware_stub.sensors import ImuSample, ObstacleFix, PoseFix

__all__ = [
    "AppliedCommand", "BoardConfig", "EstimatorConfig", "FIRMWARE_VERSION", "Firmware", "FirmwareCounters",
    "Hal", "HalSamples", "Handshake", "ImuSample", "MavlinkPositioning", "ObstacleFix", "PoseFix",
    "PositioningCounters", "PositioningSource", "config_errors", "next_cycle",
]
