"""A long lockstep soak: the pool mission flown through the emulated board, then the goal held,
for an hour of simulated time (the issue's "no drift, no growth in memory, no lost frame").

    python -m bench.soak --duration 3600 --json runs/bench/soak.json     # the benchmark
    python -m bench.soak --duration 300                                  # a few minutes

One process, the in-process run's wiring (auvhil/inprocess.py: the emulator core behind an
in-memory link, the host's LinkBoard, loop, NMPC and IIFDS), lockstep. An hour's logs would be
about a gigabyte each, so the records go to sinks that keep what is measured, not to files:

- drift: the host's clock (board time unwrapped, lockstep) against simulated time at the end;
  the board's estimate of the positioning system's clock (TIMESYNC, the system runs 20 ppm fast:
  72 ms an hour) against the truth; the vehicle's distance from the goal while holding it, first
  minute after arrival against the last (a station-keeping drift);
- memory: the process's resident set (RSS, /proc/self/statm) sampled every 60 s of simulated
  time, its growth from the first sample after the warm-up (the mission flown) to the last, and
  a least-squares slope (MB per simulated hour, bytes per host cycle); the same from the first
  sample after the monitors' exact samples and the host's trace ring are full
  (vehicle/distribution.py's EXACT_SAMPLES host cycles, 164 s at 100 Hz), from where memory is
  to stay flat;
- frames: both directions' sent and accepted counts (every frame sent accepted on this clean
  link), rejections, sequence losses, failsafes.

JSON: the figures above and the run's set-up; exit 1 when a frame was lost, a failsafe happened
or the vehicle left the goal's tolerance while holding it. The peer measured in the same run is
the first minute: the later rates are compared with it (cycle wall time, RSS).
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from collections import deque
from pathlib import Path

import numpy as np

from bench.output import json_out, write_json

PAGE = os.sysconf("SC_PAGE_SIZE")
SAMPLE_US = 60_000_000


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * PAGE / 2**20


class Soak:
    """The sinks of the two sides: they keep the counters and the samples, not the records."""

    def __init__(self, goal_m: np.ndarray, tolerance_m: float) -> None:
        self.goal_m = goal_m
        self.tolerance_m = tolerance_m
        self.samples: list[tuple[float, float, float, int]] = []   # (sim s, wall s, RSS MB, host cycles)
        self.next_sample_us = 0
        self.emulator_counters: dict = {}
        self.host_counters: dict = {}
        self.failsafes: list[str] = []
        self.events: list[str] = []
        self.host_cycles = 0
        self.arrived_us: int | None = None
        # The distance to the goal every second after arrival: the first and the last minute of
        # it and its maximum (the soak itself in bounded memory, so that its RSS is the run's).
        self.holding_first: list[tuple[float, float]] = []
        self.holding_last: deque[tuple[float, float]] = deque(maxlen=60)
        self.holding_max_m: float | None = None
        self.last_tick: dict | None = None
        self.last_cycle: dict | None = None
        self.started = time.perf_counter()

    def emulator(self, record: dict) -> None:
        kind = record.get("record")
        if kind == "tick":
            self.last_tick = record
            t_us = record["sim_time_us"]
            distance = float(np.linalg.norm(np.asarray(record["x"][:3]) - self.goal_m))
            if self.arrived_us is None and distance <= self.tolerance_m:
                self.arrived_us = t_us
            if self.arrived_us is not None and t_us % 1_000_000 == 0:
                self._held(t_us * 1e-6, distance)
            if t_us >= self.next_sample_us:
                self.samples.append((t_us * 1e-6, time.perf_counter() - self.started, rss_mb(), self.host_cycles))
                self.next_sample_us += SAMPLE_US
        elif kind == "event":
            self.events.append(f"{record['sim_time_us'] * 1e-6:.3f} s {record['event']}: {record['detail']}")
            if record["event"] == "mode" and record["detail"].startswith("FAILSAFE"):
                self.failsafes.append(self.events[-1])
        elif kind == "footer":
            self.emulator_counters = record["counters"]

    def _held(self, t_s: float, distance_m: float) -> None:
        if not self.holding_first or t_s - self.holding_first[0][0] < 60:
            self.holding_first.append((t_s, distance_m))
        self.holding_last.append((t_s, distance_m))
        self.holding_max_m = distance_m if self.holding_max_m is None else max(self.holding_max_m, distance_m)

    def host(self, record: dict) -> None:
        kind = record.get("record")
        if kind == "cycle":
            self.host_cycles += 1
            self.last_cycle = record
        elif kind == "footer":
            self.host_counters = record["counters"]


def memory_growth(samples: list[tuple[float, float, float, int]], warm_s: float, from_cycle: int = 0) -> dict:
    """RSS growth over the samples from `warm_s` (simulated) and `from_cycle` (host cycles) on."""
    after = [s for s in samples if s[0] >= warm_s and s[3] >= from_cycle]
    if len(after) < 2:
        return {"samples": len(after), "note": "too short for a slope: run 2 sampled minutes beyond its start"}
    t = np.asarray([s[0] for s in after])
    rss = np.asarray([s[2] for s in after])
    cycles = np.asarray([s[3] for s in after], dtype=float)
    slope_mb_per_s = float(np.polyfit(t, rss, 1)[0])
    per_cycle = float(np.polyfit(cycles, rss * 2**20, 1)[0]) if cycles[-1] > cycles[0] else None
    return {"samples": len(after), "first_mb": float(rss[0]), "last_mb": float(rss[-1]), "max_mb": float(rss.max()),
            "growth_mb": float(rss[-1] - rss[0]), "slope_mb_per_hour": slope_mb_per_s * 3600,
            "slope_bytes_per_host_cycle": per_cycle,
            "max_rss_kernel_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def frames(emulator: dict, host: dict) -> dict:
    h, b = host.get("link", {}), emulator.get("link", {})
    rejects = ("bad_crc", "bad_length", "unknown_id", "wrong_version", "truncated")
    return {"host_to_board": {"sent": h.get("messages_tx"), "accepted": b.get("messages_rx"),
                              "lost": (h.get("messages_tx") or 0) - (b.get("messages_rx") or 0),
                              "rejected": sum(b.get(k, 0) for k in rejects), "seq_lost": b.get("seq_lost")},
            "board_to_host": {"sent": b.get("messages_tx"), "accepted": h.get("messages_rx"),
                              "lost": (b.get("messages_tx") or 0) - (h.get("messages_rx") or 0),
                              "rejected": sum(h.get(k, 0) for k in rejects), "seq_lost": h.get("seq_lost"),
                              "tx_dropped": emulator.get("firmware", {}).get("tx_dropped")}}


def run(duration_s: float, out: Path, scenario: str = "pool", seed: int | None = None) -> dict:
    from auvhil.host_flight import build_flight, fly
    from auvhil.inprocess import InProcessEmulator
    from auvhil.provenance import provenance
    from emulator.world import load_world
    from host.board import TimeMode
    from host.link_board import LinkBoard
    from host.mission import load_mission
    from vehicle.distribution import EXACT_SAMPLES

    mission = load_mission(scenario)
    world = load_world(mission.path)
    world = world.with_seed(seed) if seed is not None else world
    flight = build_flight(mission)
    soak = Soak(np.asarray(mission.goal_m, dtype=float), mission.mission.goal_tolerance_m)
    out.mkdir(parents=True, exist_ok=True)
    emu = InProcessEmulator(world, out, sink=soak.emulator)
    started = time.perf_counter()
    # settle_s beyond the duration: the host holds the goal until the duration ends.
    end = fly(mission, flight, lambda: LinkBoard(emu.host_link, TimeMode.LOCKSTEP), soak.host,
              mode=TimeMode.LOCKSTEP, link="memory:serial", duration_s=duration_s, settle_s=duration_s + 1,
              provenance=provenance())
    wall_s = time.perf_counter() - started
    board_end = emu.finish()
    core = emu.core
    tick, cycle = soak.last_tick, soak.last_cycle
    sim_s = tick["sim_time_us"] * 1e-6
    host_clock_drift_us = (cycle["time_us"] - (cycle["board_time_us"] - core.board_clock_start_us) % 2**32
                           if cycle and cycle.get("board_time_us") is not None else None)
    minute = [d for _, d in soak.holding_first]
    last_minute = [d for _, d in soak.holding_last]
    warm_s = (soak.arrived_us or 0) * 1e-6 + 5.0
    result = {
        "benchmark": "soak", "scenario": mission.name, "seed": world.seed, "mode": "lockstep",
        "duration_s": duration_s, "sim_time_s": sim_s, "wall_time_s": wall_s, "real_time_factor": sim_s / wall_s,
        "host_cycles": soak.host_cycles, "ticks": core.ticks,
        "host_end": {"code": end.code, "reason": getattr(end, "reason", None),
                     "error": None if end.error is None else str(end.error)},
        "board_end": {"ok": board_end.ok, "reason": board_end.reason},
        "drift": {
            "host_clock_minus_board_clock_us": host_clock_drift_us,
            "goal_arrival_s": None if soak.arrived_us is None else soak.arrived_us * 1e-6,
            "holding_distance_first_minute_m": {"mean": float(np.mean(minute)), "max": float(np.max(minute))}
            if minute else None,
            "holding_distance_last_minute_m": {"mean": float(np.mean(last_minute)), "max": float(np.max(last_minute))}
            if last_minute else None,
            "left_tolerance_while_holding": (soak.holding_max_m is not None
                                             and soak.holding_max_m > mission.mission.goal_tolerance_m),
            "positioning_clock": _positioning_clock(core),
        },
        "memory": memory_growth(soak.samples, warm_s),
        "memory_once_exact_caps_full": {"from_host_cycle": EXACT_SAMPLES,
                                        **memory_growth(soak.samples, warm_s, EXACT_SAMPLES)},
        "wall_per_sim_s": _pace(soak.samples, warm_s),
        "frames": frames(soak.emulator_counters, soak.host_counters),
        "failsafes": soak.failsafes,
        "events": soak.events[:50],
    }
    f = result["frames"]
    result["ok"] = (f["host_to_board"]["lost"] == 0 and f["board_to_host"]["lost"] == 0 and not soak.failsafes
                    and not result["drift"]["left_tolerance_while_holding"])
    return result


def _positioning_clock(core) -> dict | None:
    """The board's TIMESYNC estimate of the positioning system's clock offset against the true
    one at the end (the system runs [sensors.positioning] clock_drift_ppm fast)."""
    link, parser = core.positioning_link, getattr(core, "positioning_input_parser", None)
    if link is None or link.system is None or parser is None or parser.offset_ns is None:
        return None
    t = core.now_us
    true_offset_us = link.system.clock_us(t) - core.hal.board_time(t)
    error_us = (parser.offset_ns // 1000 - true_offset_us + 2**31) % 2**32 - 2**31   # the board clock is a u32
    return {"estimated_offset_us": parser.offset_ns // 1000, "true_offset_us": true_offset_us, "error_us": error_us}


def _pace(samples, warm_s: float) -> dict | None:
    """Wall seconds per simulated second over the first and the last sampled minute after the
    warm-up: a run that slows as it goes (a growing list scanned every cycle) shows here."""
    after = [s for s in samples if s[0] >= warm_s]
    if len(after) < 3:
        return None
    first = (after[1][1] - after[0][1]) / (after[1][0] - after[0][0])
    last = (after[-1][1] - after[-2][1]) / (after[-1][0] - after[-2][0])
    return {"first_minute": first, "last_minute": last, "ratio_last_to_first": last / first}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=3600.0, help="simulated seconds (default: 3600)")
    parser.add_argument("--scenario", default="pool")
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--out", default="runs/bench/soak", help="working directory")
    parser.add_argument("--json", type=json_out, default=None, help="write the result here (default: stdout only)")
    args = parser.parse_args(argv)
    result = run(args.duration, Path(args.out), args.scenario, args.seed)
    print(write_json(args.json, result))
    return 0 if result["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
