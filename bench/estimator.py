"""Accuracy of the board's state estimator (firmware_stub/estimator.py) against known motion.

    python -m bench.estimator [--json OUT] [--duration S] [--jerk-noise Q ...]

For three positioning systems (a fast tank motion-capture system, a slower one, an acoustic
one: rate, noise, latency) and two motions at BlueROV2 speeds (a 2 m circle at 1 m/s: 0.5 m/s^2
of centripetal acceleration that never stops; a start-accelerate-cruise-brake-stop cycle), it
feeds IMU samples every 10 ms and noisy, late fixes, and reports the RMS error of the estimate
the board would send in STATE (predicted to the tick time) against the true position and
velocity at that time. Deterministic (seeded noise); no timing, so the machine does not matter.
docs/FIRMWARE.md quotes its table.
"""

from __future__ import annotations

import argparse
import math
import random
from collections.abc import Callable, Iterator

from bench.output import json_out, write_json
from firmware_stub import EstimatorConfig, ImuSample, PoseFix
from firmware_stub.estimator import Estimate, Estimator, wrap_pi

U32 = 0xFFFF_FFFF
TICK_US = 10_000
SETTLE_US = 3_000_000  # the error is taken after this: the filter has converged from its start
Trajectory = Callable[[float], tuple[float, float, float]]

POSITIONING = {
    # name: (fix period us, noise std m, latency us)
    "mocap 100 Hz, 1 mm, 10 ms": (10_000, 0.001, 10_000),
    "mocap 50 Hz, 2 mm, 20 ms": (20_000, 0.002, 20_000),
    "acoustic 10 Hz, 20 mm, 100 ms": (100_000, 0.02, 100_000),
}


def circle(radius_m: float, speed_mps: float) -> Trajectory:
    """A horizontal circle at 1 m depth."""
    omega = speed_mps / radius_m
    return lambda t: (radius_m * math.cos(omega * t), radius_m * math.sin(omega * t), 1.0)


def start_stop(t: float) -> tuple[float, float, float]:
    """Every 8 s: 0.5 m/s^2 for 2 s, 1 m/s for 3 s, -1 m/s^2 for 1 s, rest 2 s (4.5 m per lap)."""
    lap, s = divmod(t, 8.0)
    if s < 2:
        x = 0.25 * s * s
    elif s < 5:
        x = 1.0 + (s - 2)
    elif s < 6:
        x = 4.0 + (s - 5) - 0.5 * (s - 5) ** 2
    else:
        x = 4.5
    return 4.5 * lap + x, 0.0, 1.0


MOTIONS: dict[str, Trajectory] = {"circle 2 m at 1 m/s": circle(2.0, 1.0), "start-stop": start_stop}


def drive(estimator: Estimator, truth: Trajectory, yaw: Callable[[float], float], *, start_us: int = 0,
          duration_s: float = 4.0, fix_period_us: int = 20_000, latency_us: int = 40_000, noise_m: float = 0.0,
          imu_yaw_offset: float = 0.0, seed: int = 1) -> Iterator[tuple[int, Estimate, tuple, list]]:
    """Feed IMU samples every tick and fixes every `fix_period_us`, measured `latency_us` before
    they arrive; yield (tick time, estimate, true position, true NED velocity) per tick."""
    rnd = random.Random(seed)
    for k in range(int(duration_s * 1e6) // TICK_US):
        t_us = k * TICK_US
        now = (start_us + t_us) & U32
        t = t_us * 1e-6
        estimator.imu(ImuSample(now, 0.0, 0.0, wrap_pi(yaw(t) + imu_yaw_offset), 0.0, 0.0, 0.0), now)
        if t_us % fix_period_us == 0 and t_us >= latency_us:
            t_meas = t - latency_us * 1e-6
            position = [c + rnd.gauss(0, noise_m) for c in truth(t_meas)]
            estimator.pose(PoseFix((now - latency_us) & U32, *position, yaw(t_meas)), now)
        dt = 1e-4
        velocity = [(b - a) / dt for a, b in zip(truth(t - dt / 2), truth(t + dt / 2))]
        yield now, estimator.estimate(now), truth(t), velocity


def errors(config: EstimatorConfig, truth: Trajectory, period_us: int, noise_m: float, latency_us: int,
           duration_s: float) -> dict[str, float]:
    """RMS position and velocity error after the settling time."""
    out = list(drive(Estimator(config), truth, lambda t: 0.0, duration_s=duration_s, fix_period_us=period_us,
                     noise_m=noise_m, latency_us=latency_us))[SETTLE_US // TICK_US:]
    pos = math.sqrt(sum(math.dist((e.x, e.y, e.z), p) ** 2 for _, e, p, _ in out) / len(out))
    vel = math.sqrt(sum(math.dist((e.u, e.v, e.w), v) ** 2 for _, e, _, v in out) / len(out))
    return {"position_rms_mm": round(pos * 1000, 2), "velocity_rms_cm_s": round(vel * 100, 2)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.estimator", description=__doc__.split("\n")[0])
    parser.add_argument("--json", type=json_out, help="write the results here")
    parser.add_argument("--duration", type=float, default=24.0, help="seconds of motion per case (default 24)")
    parser.add_argument("--jerk-noise", type=float, nargs="+", default=[0.1, 0.3, 1.0],
                        help="jerk_noise values to compare (the default config's is 0.3)")
    args = parser.parse_args(argv)
    if not args.duration * 1e6 > SETTLE_US + TICK_US:
        parser.error(f"--duration {args.duration:g}: must be longer than the {SETTLE_US / 1e6:g} s settling time")
    results = []
    for jerk in args.jerk_noise:
        for system, (period, noise, latency) in POSITIONING.items():
            config = EstimatorConfig(position_noise_m=noise, jerk_noise=jerk)
            for motion, truth in MOTIONS.items():
                row = {"jerk_noise": jerk, "positioning": system, "motion": motion,
                       **errors(config, truth, period, noise, latency, args.duration)}
                results.append(row)
                print(f"jerk {jerk:<4} {system:<30} {motion:<20} position {row['position_rms_mm']:6.2f} mm  "
                      f"velocity {row['velocity_rms_cm_s']:6.2f} cm/s")
    write_json(args.json, {"duration_s": args.duration, "results": results})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
