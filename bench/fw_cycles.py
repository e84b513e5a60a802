"""The firmware's cost per tick: instructions of the STM32F405 image under QEMU's -icount, and, on
this machine for the same traffic, the C host build and the Python stub.

    python -m bench.fw_cycles [--cycles N] [--shifts 3,5] [--json OUT]

A heavy lockstep session, every cycle: an IMU sample and a positioning fix (100 Hz), all eight
obstacle slots updated, a command whose forces sweep through the clamp, a heartbeat every 10
cycles, a time sync every 100, and every 50 cycles a flood of host frames that fills the
firmware's 1024-byte receive budget. Each TICK asks for COUNTERS, whose tick_cycles_last is the
tick's cost from the board's own clock (plat_cycles):

  qemu    under `-icount shift=S,sleep=off` every instruction advances QEMU's virtual clock by
          2^S ns and SysTick counts that clock at 168 MHz, so instructions = counts / (0.168 2^S).
          Two shifts are run: equal instruction counts show the conversion holds.
  posix   the host build's tick in nanoseconds (CLOCK_MONOTONIC), the same session;
  python  the stub (firmware_stub.Firmware) replaying the same bytes, samples and ticks, each
          tick timed with perf_counter.

Reported per tick kind (the cycle-boundary tick that sends STATE, the tick that applies the
command, the flood's tick): p50, p99, max, and the worst case against the 10 ms cycle at 168 MHz
assuming one instruction per cycle (the M4 executes most in one; flash wait states and the
soft-double divisions of the wire rounding add some). Instruction counts are deterministic; the
PC times are of a shared machine: quote medians and the C / Python ratio.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np

from bench.fw_board import LockstepHost, replay_stub
from bench.output import json_out, write_json
from emulator.board_process import missing_tools, posix_board, qemu_board
from protocol import handshake, plant_link, spec
from protocol.codec import make

ROOT = Path(__file__).resolve().parents[1]
IMAGE = ROOT / "build" / "fw" / "stm32" / "auvhil_fw_qemu.elf"
PROGRAM = ROOT / "build" / "fw" / "host" / "auvhil-fw"
CORE_HZ = 168e6
FLOOD_EVERY, FLOOD_FRAMES = 50, 76  # 76 HEARTBEAT frames of 13 B = 988 B, under the 1024 B budget
U32 = 0xFFFF_FFFF


class HeavySession(LockstepHost):
    """LockstepHost with the bench's traffic; every TICK reports the tick's cost."""

    def __init__(self, link) -> None:
        super().__init__(link)
        self.costs: list[tuple[str, int]] = []  # (kind, tick_cycles_last)
        self.kind = "boundary"

    def sensors(self, k: int, t: int) -> None:
        s = 0.01 * k
        self.sample("IMU", meas_time_us=t, roll=0.02 * math.sin(s), pitch=0.01 * math.cos(s), yaw=0.5 * s - 1.0,
                    p=0.02 * math.cos(s), q=-0.01 * math.sin(s), r=0.05)
        self.sample("POSE", meas_time_us=(t - 5000) & U32, north=1.0 + math.sin(s), east=2.0 - math.cos(s),
                    down=0.5 + 0.01 * s, yaw=0.5 * s - 1.0)
        for slot in range(spec.MAX_OBSTACLES):
            self.sample("OBSTACLE_FIX", meas_time_us=(t - 3000) & U32, slot=slot, shape=1 + slot % 4,
                        semi_a=0.25, semi_b=0.3, semi_c=0.5, exp_p=1.0, exp_q=1.0, exp_r=2.0,
                        x=2.0 + slot, y=math.sin(s + slot), z=0.5, vx=0.1, vy=0.0, vz=0.0)

    def tick(self, t: int, flags: int = 0):
        output = super().tick(t, flags | plant_link.TICK_REPORT_COUNTERS)
        self.costs.append((self.kind, self.link.take("COUNTERS").tick_cycles_last))
        self.kind = "command"  # the second tick of a cycle applies the host's frames
        return output

    def cycle(self, k: int, frames: list) -> None:
        self.kind = "boundary"
        super().cycle(k, frames)
        if k % FLOOD_EVERY == FLOOD_EVERY - 1:
            self.costs[-1] = ("flood", self.costs[-1][1])


def script(k: int, state_time_us: int) -> list:
    frames = []
    if k == 2:
        frames.append(handshake.hello(spec.Role.HOST, (0, 1, 0)))
    if k >= 3 and k % 10 == 3:
        frames.append(make("HEARTBEAT", uptime_ms=k * 10, mode=spec.Mode.ARMED))
    if k == 12:
        frames.append(make("ARM", action=spec.ArmAction.ARM))
    if k % 100 == 50:
        frames.append(make("TIME_SYNC_REQ", t1_host_us=k))
    if k > 12:
        frames.append(make("THRUSTER_CMD", state_time_us=state_time_us, host_cycle=k & 0xFFFF,
                           **{f"thrust_{j + 1}": 60.0 * math.sin(0.05 * k + j) for j in range(8)}))
    if k % FLOOD_EVERY == FLOOD_EVERY - 1:
        frames += [make("HEARTBEAT", uptime_ms=k * 10 + n, mode=spec.Mode.ARMED) for n in range(FLOOD_FRAMES)]
    return frames


def fly(link, cycles: int) -> HeavySession:
    link.take("PLANT_HELLO")
    session = HeavySession(link)
    for k in range(cycles):
        session.cycle(k, script(k, session.t))
    link.drain_host()
    return session


def stats(values) -> dict:
    a = np.asarray(values, dtype=float)
    return {"n": int(a.size), "p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max())}


def by_kind(costs: list[tuple[str, float]], scale: float) -> dict:
    return {kind: stats([c * scale for k, c in costs if k == kind]) for kind in ("boundary", "command", "flood")}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.fw_cycles", description=__doc__.split("\n")[0])
    parser.add_argument("--cycles", type=int, default=300)
    parser.add_argument("--shifts", default="3,5", help="icount shifts to run (comma-separated)")
    parser.add_argument("--json", type=json_out)
    args = parser.parse_args(argv)
    why = missing_tools()
    if why:
        print(f"bench.fw_cycles: {why}", file=sys.stderr)
        return 1
    subprocess.run(["make", "-s", "fw-host", "fw-stm32", f"PYTHON={sys.executable}"], cwd=ROOT, check=True)
    result = {"cycles": args.cycles, "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                                                  "python": platform.python_version()},
              "qemu": {}, "core_hz": CORE_HZ}
    for shift in (int(s) for s in args.shifts.split(",")):
        with qemu_board(IMAGE, icount_shift=shift) as link:
            session = fly(link, args.cycles)
        per_count = 1 / (CORE_HZ * 1e-9 * 2**shift)  # instructions per SysTick count
        kinds = by_kind(session.costs, per_count)
        worst = max(v["max"] for v in kinds.values())
        result["qemu"][f"shift_{shift}"] = {
            "instructions": kinds, "worst_instructions": worst,
            "worst_us_at_168mhz_1ipc": worst / CORE_HZ * 1e6,
            "worst_fraction_of_cycle": worst / CORE_HZ / (spec.CYCLE_MS * 1e-3)}
        print(f"qemu -icount shift={shift}: instructions per tick p50/p99/max "
              + "; ".join(f"{k} {v['p50']:.0f}/{v['p99']:.0f}/{v['max']:.0f}" for k, v in kinds.items())
              + f"; worst {worst:.0f} = {worst / CORE_HZ * 1e6:.0f} us at 168 MHz, 1 IPC")
    with posix_board(PROGRAM) as (_, link):
        session = fly(link, args.cycles)
    result["posix_us"] = by_kind(session.costs, 1e-3)
    python = replay_stub(session)[1]
    kinds = [k for k, _ in session.costs]
    result["python_us"] = by_kind(list(zip(kinds, python)), 1e6)
    ratio = {k: result["python_us"][k]["p50"] / result["posix_us"][k]["p50"] for k in result["posix_us"]}
    result["python_over_c_p50"] = ratio
    for name in ("posix_us", "python_us"):
        print(f"{name}: " + "; ".join(f"{k} {v['p50']:.1f}/{v['p99']:.1f}/{v['max']:.1f}"
                                      for k, v in result[name].items()) + " (p50/p99/max)")
    print("python / C host build, p50: " + ", ".join(f"{k} {v:.0f}x" for k, v in ratio.items()))
    write_json(args.json, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
