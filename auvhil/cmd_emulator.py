"""`auvhil emulator`: the interface board (the firmware stub on an emulated HAL) and the world
around it (plant, obstacles, positioning system, IMU, line model) as a process on a link.

It opens the link, prints the link spec the host must open (for a pty, `serial:/dev/pts/N`) as
its first line of standard output and writes it to --link-file (atomically), writes
DIR/emulator.jsonl (one record per board cycle, flushed) and the same records into DIR/run.mcap
(auvhil/mcap_log.py), and runs until the host leaves.
Exit status: 0 when the host disarmed and left; 1 when the host died, went silent, left the
board armed or in failsafe, was refused, never connected, or the link broke (one line on
standard error names the side); 2 for bad input (scenario, link spec, a link that cannot be
opened, an output that cannot be written); 128 + the signal's number when stopped by SIGINT or
SIGTERM (outputs neutral, the footer written). --positioning puts a real positioning system's
MAVLink in place of the emulated one (realtime only). docs/FIL.md has the details.

--firmware c|qemu|serial:HOST_DEV,PLANT_DEV runs the board's firmware elsewhere (the C firmware's
POSIX program, its STM32F405 image under QEMU, a real STM32F4) and drives it over its plant link
in lockstep; the link spec printed is then the board's own host link, which the host opens as it
would a real board's (docs/FIRMWARE.md, "Driving the board from the emulator"). A board that dies
or goes silent ends the run: exit 1, naming the board.
"""

from __future__ import annotations

import argparse

from auvhil.validation import FAULT_HELP

HELP = "The emulated interface board and world on a link (pty, serial, CAN), lockstep or real time."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="pool", help="scenario name or TOML path (default: pool)")
    parser.add_argument("--link", default="pty",
                        help="pty | serial:DEV[@BAUD] | can:INTERFACE:CHANNEL[@BITRATE] | can-pty[@BITRATE] "
                             "(default: pty)")
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default="realtime",
                        help="lockstep: simulated time waits for the host; realtime: wall-clock 100 Hz "
                             "(default: realtime, what a host that is not ours expects)")
    parser.add_argument("--link-file", default=None, help="also write the host's link spec to this file")
    parser.add_argument("--out", default="runs/emulator", help="directory for emulator.jsonl (default: runs/emulator)")
    parser.add_argument("--mcap-shared", action="store_true",
                        help="append to DIR/run.mcap, which the other side shares (auvhil run makes it); "
                             "default: start DIR/run.mcap anew")
    parser.add_argument("--grace", type=float, default=1.0,
                        help="seconds of host silence (wall clock) after which the host is dead (default: 1)")
    parser.add_argument("--start-grace", type=float, default=30.0,
                        help="seconds to wait for the host's first bytes (default: 30)")
    parser.add_argument("--seed", type=int, default=None, help="seed of every random draw (default: the scenario's)")
    parser.add_argument("--board-clock-start", type=int, default=None, metavar="US",
                        help="board clock at the start, u32 microseconds (default: the scenario's [board])")
    parser.add_argument("--await-host-return", type=float, default=0.0, metavar="S",
                        help="realtime, pty or an external board: after the host has gone, run on alone and wait this long (wall clock) "
                             "for a new host on the link (a restarted host process) (default: 0, the run ends)")
    parser.add_argument("--fault", action="append", default=[], metavar="KIND[:KEY=VALUE,...]", help=FAULT_HELP)
    parser.add_argument("--firmware", default="python", metavar="python|c|qemu|serial:HOST_DEV,PLANT_DEV",
                        help="the board's firmware: python (the stub, in this process), c (the C firmware's POSIX "
                             "program, build/fw/host/auvhil-fw), qemu (its STM32F405 image under qemu-system-arm), "
                             "serial:HOST_DEV,PLANT_DEV (a real board: USART1 for the host, USART2 the plant link): "
                             "in lockstep driven by TICKs, in realtime on the board's own clock (default: python)")
    parser.add_argument("--capture", default=None, metavar="STEM",
                        help="record the link's traffic both ways: STEM.pcap (serial or CAN), and on CAN also "
                             "STEM.log (candump) and STEM.blf (docs/RECORDING.md)")
    parser.add_argument("--positioning", default=None, metavar="udpin:HOST:PORT|serial:DEV[@BAUD]",
                        help="a real positioning system's MAVLink 2 feeds the board instead of the emulated "
                             "one (ATT_POS_MOCAP or VISION_POSITION_ESTIMATE, OBSTACLE_SUPERQUADRIC, TIMESYNC "
                             "answered); realtime mode only; udpin listens on 127.0.0.1 unless HOST is given")


def run(args: argparse.Namespace) -> int:
    import dataclasses
    import signal
    import sys
    import time

    from auvhil.provenance import provenance, write_atomically
    from auvhil.validation import parse_fault_options, writable_dir
    from emulator.board_process import FirmwareSpecError, parse_firmware_spec
    from emulator.faults import HOST_KINDS
    from emulator.core import BoardEmulator, Mode
    from emulator.drivers import LockstepDriver, RealtimeDriver
    from emulator.positioning_endpoint import PositioningSpecError, open_positioning, parse_positioning_spec
    from emulator.world import load_world
    from protocol.port import LinkKind
    from transport import CanPtySpec, CanSpec, LinkError, PtySpec, SerialSpec, open_link, parse_link_spec
    from transport.capture import CaptureWriter, capture_kind, recording
    from transport.spec import DEFAULT_CAN_BITRATE, FORMS
    from vehicle.config import ConfigError

    try:
        if not (args.grace > 0 and args.start_grace > 0):
            raise ConfigError(f"--grace {args.grace} and --start-grace {args.start_grace}: must be positive")
        world = load_world(args.scenario)
        faults = parse_fault_options(args.fault)
        for fault in faults:
            if fault.kind in HOST_KINDS:
                raise ConfigError(f"{fault.name}: the emulator cannot kill its host; `auvhil run --fault` does")
        world = world.with_faults(faults)
        if args.seed is not None:
            world = world.with_seed(args.seed)
        if args.board_clock_start is not None:
            if not 0 <= args.board_clock_start <= 0xFFFF_FFFF:
                raise ConfigError(f"--board-clock-start {args.board_clock_start}: must be a u32 (0..4294967295)")
            world = dataclasses.replace(world, board=dataclasses.replace(world.board,
                                                                         clock_start_us=args.board_clock_start))
        if not 0 <= args.await_host_return <= 600 or (args.await_host_return and args.mode != "realtime"):
            raise ConfigError(f"--await-host-return {args.await_host_return}: 0..600 s, realtime mode only (in "
                              f"lockstep the board runs on alone without waiting for a host)")
        out = writable_dir(args.out)
        firmware = parse_firmware_spec(args.firmware)
        if firmware.external and args.link != "pty":
            raise ConfigError(f"--link {args.link} with --firmware {firmware}: the host opens the board's own host "
                              f"link (the emulator prints it); leave --link out")
        if firmware.external and args.capture:
            raise ConfigError(f"--capture with --firmware {firmware}: the host talks to the board's own host link, "
                              f"which this process does not see (capture at the host: auvhil host --capture)")
        spec = parse_link_spec(args.link, role="emulator")
        positioning_spec = None
        if args.positioning is not None:
            positioning_spec = parse_positioning_spec(args.positioning)
            if args.mode != "realtime":
                raise ConfigError(f"--positioning {args.positioning}: a real positioning system runs on the wall "
                                  f"clock; use --mode realtime")
    except (ConfigError, PositioningSpecError, FirmwareSpecError) as err:
        return _fail(str(err), 2)
    except LinkError as err:
        return _fail(str(err).replace(f"\n{FORMS}", ""), 2)
    if firmware.external:
        return _run_external(args, world, firmware, out)
    kind = LinkKind.SERIAL if isinstance(spec, (PtySpec, SerialSpec)) else LinkKind.CAN
    rate = None  # a pty has no rate: the protocol's 115200 baud (LINK-SER-4)
    if isinstance(spec, SerialSpec):
        rate = spec.baudrate
    elif isinstance(spec, (CanSpec, CanPtySpec)):
        rate = spec.bitrate or DEFAULT_CAN_BITRATE
    try:
        writer, mcap, record = _open_logs(out, args.mcap_shared)
    except OSError as err:
        return _fail(f"{err.filename}: cannot write ({err.strerror or err})", 2)
    with writer, mcap:
        try:
            core = BoardEmulator(world, kind, Mode(args.mode), link_rate=rate, on_record=record,
                                 external_positioning=positioning_spec is not None)
            positioning = open_positioning(positioning_spec) if positioning_spec is not None else None
        except (ConfigError, PositioningSpecError) as err:
            return _fail(str(err), 2)
        try:
            link = open_link(spec, role="emulator")
        except LinkError as err:
            if positioning is not None:
                positioning.close()
            return _fail(f"link: {err}", 2)
        capture = None
        if args.capture:
            try:
                capture = CaptureWriter(args.capture, capture_kind(link), wall_clock=time.time_ns,
                                        clock=lambda: driver.capture_clock())
            except OSError as err:
                link.close()
                return _fail(f"--capture {args.capture}: cannot write ({err.strerror or err})", 2)
        peer = getattr(link, "peer_spec", str(spec))
        if capture is not None:
            link = recording(link, capture, side="board")
        with link:
            record(core.header_record(provenance(link=str(spec), grace_s=args.grace,
                                                       start_grace_s=args.start_grace,
                                                       positioning=str(positioning_spec) if positioning else None)))
            if args.link_file:  # before the line on stdout: whoever reads that may read the file next
                try:
                    write_atomically(args.link_file, peer + "\n")
                except OSError as err:
                    return _fail(f"--link-file {args.link_file}: cannot write ({err.strerror or err})", 2)
            print(peer, flush=True)
            print(f"emulator: {world.name}, {args.mode}, waiting for the host on {peer}"
                  + (f"; positioning from {positioning.name}" if positioning else ""), file=sys.stderr)
            stop: list[int] = []
            for signum in (signal.SIGINT, signal.SIGTERM):
                signal.signal(signum, lambda number, frame: stop.append(number))
            options = dict(grace_s=args.grace, start_grace_s=args.start_grace,
                           should_stop=lambda: signal.Signals(stop[0]).name if stop else None)
            if core.mode is Mode.LOCKSTEP:
                driver = LockstepDriver(core, link, **options)
            else:
                driver = RealtimeDriver(core, link, positioning=positioning, host_return_s=args.await_host_return,
                                        **options)
            try:
                outcome = driver.run()
            finally:
                if positioning is not None:
                    positioning.close()
                if capture is not None:
                    capture.close()
            record(core.footer_record(outcome))
    return _exit_status(outcome, stop)


def _run_external(args, world, firmware, out) -> int:
    """The world here, the board's firmware on the other end of its plant link: in lockstep, or
    in realtime on the board's own clock."""
    import signal
    import sys

    from auvhil.provenance import provenance, write_atomically
    from emulator.board_process import open_board
    from emulator.core import BoardEmulator, Mode
    from emulator.drivers import BoardRealtimeDriver, LockstepDriver
    from emulator.external_board import BoardError, BoardNotices, ExternalBoard
    from protocol.port import LinkKind
    from protocol.spec import UART_BAUD
    from vehicle.config import ConfigError

    try:
        writer, mcap, record = _open_logs(out, args.mcap_shared)
    except OSError as err:
        return _fail(f"{err.filename}: cannot write ({err.strerror or err})", 2)
    # A real board may need resetting once the emulator listens: give it the start-up grace.
    boot_s = args.start_grace if firmware.kind == "serial" else 10.0
    with writer, mcap:
        try:
            with open_board(firmware) as link:
                if firmware.kind == "serial":
                    print(f"emulator: waiting {boot_s:g} s for the board's PLANT_HELLO on {firmware.plant_device}: "
                          "reset the board now", file=sys.stderr, flush=True)
                try:
                    core = BoardEmulator(world, LinkKind.SERIAL, Mode(args.mode), on_record=record,
                                         external_board=lambda hal, config: ExternalBoard(
                                             link, hal, config, realtime=args.mode == "realtime",
                                             reply_s=args.grace, boot_s=boot_s),
                                         firmware_name=str(firmware))
                except ConfigError as err:
                    return _fail(str(err), 2)
                except BoardError as err:
                    return _fail(f"board ({firmware}): {err}", 1)
                peer = f"serial:{link.host_path}" + (f"@{UART_BAUD}" if firmware.kind == "serial" else "")
                record(core.header_record(provenance(link=peer, grace_s=args.grace,
                                                           start_grace_s=args.start_grace, positioning=None)))
                if args.link_file:
                    try:
                        write_atomically(args.link_file, peer + "\n")
                    except OSError as err:
                        return _fail(f"--link-file {args.link_file}: cannot write ({err.strerror or err})", 2)
                print(peer, flush=True)
                print(f"emulator: {world.name}, {args.mode}, board {firmware}; waiting for the host on {peer}",
                      file=sys.stderr)
                stop: list[int] = []
                for signum in (signal.SIGINT, signal.SIGTERM):
                    signal.signal(signum, lambda number, frame: stop.append(number))
                options = dict(grace_s=args.grace, start_grace_s=args.start_grace,
                               should_stop=lambda: signal.Signals(stop[0]).name if stop else None)
                if core.mode is Mode.LOCKSTEP:
                    driver = LockstepDriver(core, BoardNotices(link), **options)
                else:
                    driver = BoardRealtimeDriver(core, BoardNotices(link), host_return_s=args.await_host_return,
                                                 **options)
                outcome = driver.run()
                record(core.footer_record(outcome))
        except FileNotFoundError as err:
            return _fail(f"--firmware {firmware}: {err}", 2)
    return _exit_status(outcome, stop)


def _open_logs(out, shared: bool):
    """emulator.jsonl and run.mcap (appended to when `shared`), and the sink writing both."""
    from auvhil.mcap_log import MCAP_LOG, McapLog, logged
    from vehicle.jsonl import JsonlWriter

    writer = JsonlWriter(out / "emulator.jsonl")
    try:
        mcap = McapLog(out / MCAP_LOG, "emulator", shared=shared)
    except OSError:
        writer.close()
        raise
    return writer, mcap, logged(writer, mcap)


def _fail(message: str, status: int) -> int:
    import sys

    print(f"emulator: error: {message}", file=sys.stderr)
    return status


def _exit_status(outcome, stop: list[int]) -> int:
    """The process's exit status from how the run ended (the module's docstring lists them)."""
    import sys

    if outcome.reason == "stopped":
        print(f"emulator: {outcome.message}", file=sys.stderr)
        return 128 + stop[0]
    if not outcome.ok:
        return _fail(outcome.message, 1)
    print(f"emulator: {outcome.message}", file=sys.stderr)
    return 0
