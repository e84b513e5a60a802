"""`auvhil run`: the main job (`make run`). The emulator (board firmware + world) and the host
(IIFDS + NMPC) as two OS processes over a pty serial line or CAN, lockstep or real time, with a
live progress bar, then the summary, both logs, run.mcap and the plots in --out; --live serves
run.mcap's channels to Foxglove while the run flies (auvhil/live.py).

Exit status (docs/FIL.md, "Exit status"):
  0  the run completed and every monitor held (goal reached, no collision, no deadline miss,
     no command or PWM limit violation, finite state)
  1  a monitor's limit was broken: summary.json's `failed_monitors` names which (deadline misses:
     any cycle whose own CPU time exceeded the period, and in realtime more wall-clock misses
     than --allow-deadline-misses)
  2  bad input (scenario, option, output directory)
  3  a side failed: it crashed, was refused, went silent, or the run stalled (the summary is
     still written from what the logs hold; `outcome` says which side)
  4  the two sides' frame counters do not reconcile (summary.json `frames` says where)
  128+N  stopped by signal N (130: Ctrl-C), both sides stopped cleanly
"""

from __future__ import annotations

import argparse

from auvhil import ground_control
from auvhil.validation import FAULT_HELP

HELP = "The main job: emulator and host as two processes over a pty or CAN; summary, logs, plots."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="pool", help="scenario name or TOML path (default: pool)")
    parser.add_argument("--link", choices=("pty", "can"), default="pty",
                        help="pty: a serial line on a pseudo-terminal; can: CAN through the emulator's slcan "
                             "adapter on a pty (python-can's slcan interface on the host) (default: pty)")
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                        help="lockstep: the emulator's simulated time waits for the host (deterministic); "
                             "realtime: both at wall-clock 100 Hz (default: lockstep)")
    parser.add_argument("--firmware", default="python", metavar="python|c|qemu|serial:HOST_DEV,PLANT_DEV",
                        help="the board's firmware: python (the stub, in the emulator's process), c (the C "
                             "firmware's POSIX program), qemu (its STM32F405 image under qemu-system-arm), "
                             "serial:HOST_DEV,PLANT_DEV (a real STM32F4: the host on its USART1, the emulator's "
                             "plant on its USART2); all but python over a serial host link, the board's own "
                             "(default: python)")
    parser.add_argument("--duration", type=float, default=None, help="simulated seconds at most (default: the scenario's)")
    parser.add_argument("--seed", type=int, default=None, help="seed of the world's random draws (default: the scenario's)")
    parser.add_argument("--out", default="runs/pool", help="output directory (default: runs/pool)")
    parser.add_argument("--grace", type=float, default=1.0,
                        help="wall-clock seconds of silence after which either side declares the other dead (default: 1)")
    parser.add_argument("--allow-deadline-misses", type=int, default=0, metavar="N",
                        help="realtime: wall-clock deadline misses the monitor lets pass, for a shared CI machine; "
                             "cycles whose own CPU time exceeds the period never pass (default: 0)")
    parser.add_argument("--fault", action="append", default=[], metavar="KIND[:KEY=VALUE,...]", help=FAULT_HELP)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (logs only)")
    parser.add_argument("--no-plots", action="store_true", help="summary and logs only")
    parser.add_argument("--no-capture", action="store_true",
                        help="do not record the link's traffic (default: the emulator writes capture.pcap, on CAN "
                             "also capture.log and capture.blf; docs/RECORDING.md)")
    ground_control.add_arguments(parser)   # the host process's endpoint: passed through to it
    parser.add_argument("--live", type=int, nargs="?", const=8765, default=None, metavar="PORT",
                        help="serve run.mcap's channels over the Foxglove WebSocket protocol on 127.0.0.1:PORT "
                             "while the run flies (default port 8765; 0: any free port); Foxglove: Open "
                             "connection, ws://127.0.0.1:PORT")
    parser.add_argument("--live-wait", type=float, default=0.0, metavar="S",
                        help="with --live: wait up to S seconds for a client to subscribe before starting the "
                             "run, so it sees every cycle (default: 0, start at once)")


def run(args: argparse.Namespace) -> int:
    import sys
    from pathlib import Path

    from auvhil.live import LiveView
    from auvhil.mcap_log import MCAP_LOG
    from auvhil.report import EXIT_INPUT, exit_status, finish
    from auvhil.supervisor import RunOptions, Supervisor
    from auvhil.validation import check_duration, load_checked, parse_fault_options, writable_dir
    from emulator.board_process import FirmwareSpecError, parse_firmware_spec
    from emulator.faults import HOST_KINDS, check_faults_for
    from emulator.world import load_world
    from vehicle.config import ConfigError

    try:
        scenario = load_checked(args.scenario)
        duration = scenario.duration_s if args.duration is None else args.duration
        check_duration(duration, 1.0 / scenario.run.rate_hz)
        if args.seed is not None and args.seed < 0:
            raise ConfigError(f"--seed {args.seed}: must be >= 0")
        if not 0 < args.grace <= 60:
            raise ConfigError(f"--grace {args.grace}: must be in (0, 60] s")
        if args.allow_deadline_misses < 0:
            raise ConfigError(f"--allow-deadline-misses {args.allow_deadline_misses}: must be >= 0")
        given = parse_fault_options(args.fault)
        faults = load_world(scenario.path).faults + given
        check_faults_for(faults, serial=args.link == "pty", host_process=True)
        for fault in faults:
            if fault.kind == "host_kill" and fault.params.restart_after_s is not None and args.mode != "realtime":
                raise ConfigError(f"{fault.name}: a restarted host needs --mode realtime (in lockstep the board "
                                  f"runs on alone after its host died, without waiting for another)")
        ground_control.check(args)
        firmware = parse_firmware_spec(args.firmware)
        if firmware.external and args.link != "pty":
            raise ConfigError(f"--firmware {firmware}: an external board flies over a serial host link, its own "
                              f"(got --link {args.link})")
        if args.live is not None and not 0 <= args.live <= 65535:
            raise ConfigError(f"--live {args.live}: a TCP port, 0..65535")
        if not 0 <= args.live_wait <= 3600 or (args.live_wait and args.live is None):
            raise ConfigError(f"--live-wait {args.live_wait}: 0..3600 s, with --live")
        out = writable_dir(args.out)
        live = None if args.live is None else LiveView(Path(out) / MCAP_LOG, args.live)
    except (ConfigError, FirmwareSpecError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except RuntimeError as exc:   # foxglove-sdk: the port is taken, or cannot be bound
        print(f"error: --live {args.live}: cannot serve on 127.0.0.1 ({exc})", file=sys.stderr)
        return EXIT_INPUT
    if live is not None:
        print(f"live: Foxglove WebSocket server at {live.url}", file=sys.stderr, flush=True)
    options = RunOptions(scenario=scenario.path, out_dir=Path(out), link=args.link, mode=args.mode,
                         firmware=str(firmware),
                         duration_s=args.duration, seed=args.seed, grace_s=args.grace,
                         progress=not args.no_progress and sys.stderr.isatty(),
                         host_faults=tuple(f for f in faults if f.kind in HOST_KINDS),
                         emulator_args=tuple(a for f, text in zip(given, args.fault) if f.kind not in HOST_KINDS
                                             for a in ("--fault", text)),
                         host_args=tuple(ground_control.pass_through(args)), capture=not args.no_capture,
                         live_wait_s=args.live_wait)
    outcome = Supervisor(options, scenario.path, scenario.goal_m, duration, live=live).run()
    summary = finish(scenario, out, link=args.link, mode=args.mode, outcome=outcome, plots=not args.no_plots,
                     allowed_deadline_misses=args.allow_deadline_misses)
    return exit_status(summary, outcome)
