"""The emulator core: the interface board and the world around it, in simulated time, without I/O.

    core = BoardEmulator(load_world("pool"), LinkKind.SERIAL, Mode.LOCKSTEP, on_record=writer.write)
    core.host_input([b"..."])     # what the host sent (bytes chunks, or (id, data) CAN frames)
    core.step()                   # lockstep: on to the next 10 ms boundary (realtime: advance(now_us))
    core.take_output()            # what the board sent the host since, to write to the link

It runs the firmware stub (firmware_stub.Firmware) on an emulated HAL (emulator/hal.py). The
firmware's PWM outputs, integer microseconds, drive the plant through the forward T200 map
(vehicle/thrusters.py pwm_to_thrust), so the firmware's clamp, the pulse quantisation and the
dead band act on the vehicle; the plant (emulator/plant.py) integrates piecewise between the
moments an output changes, in integer microseconds. The positioning system and the IMU
(emulator/sensors.py) sample the true state and the obstacles' true motion and deliver after
their latencies; the host only ever sees the firmware's estimate (STATE). An optional line model
(emulator/line.py) times, loses and corrupts the serial bytes both ways.

Time: one clock, this one. Simulated time is an integer count of microseconds from the moment
the host's first bytes arrived (the world is frozen until then); the board clock is that plus
[board] clock_start_us, modulo 2^32; the board cycle is CYCLE_MS. docs/FIL.md states the
lockstep contract this class implements; the drivers (emulator/lockstep.py, emulator/realtime.py)
do the waiting and the I/O around it.

Lockstep: after each boundary k the core knows whether STATE k reached the host intact (it
decodes what the host will receive, after the line model), and `wait_for` says what the driver
must wait for before `step()`: "connect" (the host's first bytes), "rest" (the rest of a message
whose first part came: a read may cut a write anywhere, and a window's input is handed over
whole), "answer" (the THRUSTER_CMD whose state_time_us is STATE k's time, seen in the raw bytes
from the host before the line model), "bytes" (no STATE stream: not handshaken and nothing from
the host on its way), or None (go on).
Everything the host sent in window k is delivered to the firmware together, at t_k + L without a
line model (L: [lockstep] command_latency_us, default from the wire times, see
world.default_command_latency_us), or handed to the line when the host would have sent it:
STATE k's arrival at the host plus [lockstep] host_compute_us. So the trace never depends on the
machine or on how the host's bytes were cut into reads.

Realtime: `advance(now_us)` with wall-clock time; host input is delivered when it arrives and
the firmware ticks then and at every boundary; lateness acts on the vehicle and is recorded.
An external board in realtime ticks on its own clock: `await_board()` until its first cycle
after the host's handshake (simulated time 0, that cycle's board time the clock's start), then
`advance(now_us)` steps the world, sends the samples as they arrive and applies what the board
reported (its pulses when they come, a record per cycle with its lateness on the board's own
grid). The board clock is the board's: simulated time maps to it by the offset its reports show
(the largest of board time minus arrival over the last BOARD_OFFSET_WINDOW, so that a sample is
never stamped in the board's future, where the firmware would refuse it).
"""

from __future__ import annotations

import dataclasses
import enum
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from emulator.faults import LINK_KINDS, Fault, check_faults_for, clock_start_for, of_kind
from emulator.hal import EmulatedHal
from emulator.line import CanFaultLine, SerialLine
from emulator.monitors import PwmLimitMonitor, bounded_us, distribution
from emulator.plant import Plant
from emulator.positioning_link import PositioningLink
from emulator.sensors import Imu, PositioningSystem, source_rng
from emulator.world import LineConfig, World, default_command_latency_us
from firmware_stub import BoardConfig, Firmware, Handshake, MavlinkPositioning
from protocol import spec
from protocol.clock import Unwrapper, diff_u32
from protocol.mavlink import dialect
from protocol.port import LinkKind, make_port
from protocol.sequence import SeqEvent
from transport.spec import DEFAULT_CAN_BITRATE
from vehicle.config import ConfigError
from vehicle.thrusters import pwm_to_thrust

CYCLE_US = spec.CYCLE_MS * 1000
STATE_ID = spec.BY_NAME["STATE"].id
COMMAND_ID = spec.BY_NAME["THRUSTER_CMD"].id
HELLO_ID = spec.BY_NAME["HELLO"].id
NEVER = 1 << 62
# Faults that act on the plant and the sensors the emulator owns, so also on a board it does not run.
EXTERNAL_BOARD_FAULT_KINDS = ("positioning_dropout", "stuck_thruster", "current_gust", "host_kill")
BOARD_OFFSET_WINDOW = 64
"""Realtime, an external board: its reports (about half a second) over which the board clock's
offset from simulated time is taken, so that a clock running slower than the wall's is followed."""
FREE_RUN_LIMIT_US = (spec.LIMIT["CMD_TIMEOUT_MS"] + spec.LIMIT["HEARTBEAT_TIMEOUT_MS"]) * 1000 + 2 * CYCLE_US
"""After the host is lost, the board runs on by itself at most this long: every watchdog that
can fire has fired (the heartbeat timeout is the longest) and a cycle has shown the outputs."""


class Mode(str, enum.Enum):
    LOCKSTEP = "lockstep"
    REALTIME = "realtime"


@dataclass(frozen=True)
class Outcome:
    """How a run ended. `side` names who ended it when it was not clean: "host" or "link"."""

    ok: bool
    reason: str
    message: str
    side: str | None = None


class BoardEmulator:
    def __init__(self, world: World, link: LinkKind, mode: Mode | str, *, link_rate: int | None = None,
                 command_latency_us: int | None = None,
                 on_record: Callable[[dict[str, Any]], None] | None = None,
                 external_positioning: bool = False,
                 external_board: Callable[[EmulatedHal, BoardConfig], Any] | None = None,
                 firmware_name: str = "python") -> None:
        """`link_rate`: the link's baud (serial) or bit rate (CAN), for the default lockstep
        latency and the line model (default 115200 baud, 500 kbit/s). `command_latency_us`
        overrides [lockstep] command_latency_us. `external_positioning`: a real positioning
        system's MAVLink feeds the board (the driver hands its bytes to `positioning_input`)
        instead of the emulated one; realtime only (its clock is the wall's).
        `external_board(hal, config)`: the firmware runs on another processor, driven over its
        plant link (emulator/external_board.py ExternalBoard); the host input is then its
        RX_FRAME notices, and `firmware_name` says which board it is in the log."""
        self.world = world
        self.external = external_board is not None
        self.firmware_name = firmware_name
        if self.external:
            _check_external(world, link, external_positioning)
        self.mode = Mode(mode)
        self.link_kind = link
        self.link_rate = link_rate or (spec.UART_BAUD if link is LinkKind.SERIAL else DEFAULT_CAN_BITRATE)
        lockstep = world.lockstep
        self.command_latency_us = (command_latency_us or lockstep.command_latency_us
                                   or default_command_latency_us(link, self.link_rate, lockstep.host_compute_us))
        if not 1 <= self.command_latency_us <= 1_000_000:
            raise ConfigError(f"command latency {self.command_latency_us!r} us: must be 1..1000000")
        self._on_record = on_record or (lambda record: None)
        faults = world.faults
        check_faults_for(faults, serial=link is LinkKind.SERIAL, host_process=True)
        self._up = self._down = None  # host -> board, board -> host line models
        link_faults = of_kind(faults, *LINK_KINDS)
        if link is LinkKind.CAN and world.line.enabled:
            raise ConfigError(f"{world.path} [line] enabled: the line model is a serial line's; this link is CAN")
        if link is LinkKind.CAN and link_faults:
            self._up, self._down = (
                CanFaultLine(self.link_rate, tuple(f for f in link_faults if f.acts_on(d)),
                             source_rng(world.seed, f"faults.{d}"))
                for d in ("host_to_board", "board_to_host"))
        elif world.line.enabled or link_faults:
            # A link fault puts the line model on the link (wire timing, the damage counted).
            line = world.line if world.line.enabled else dataclasses.replace(LineConfig(), enabled=True)
            baud = line.baud or self.link_rate
            self._up, self._down = (
                SerialLine(line, baud, source_rng(world.seed, f"line.{d}"),
                           faults=tuple(f for f in link_faults if f.acts_on(d)),
                           fault_rng=source_rng(world.seed, f"faults.{d}"))
                for d in ("host_to_board", "board_to_host"))
        if of_kind(faults, "clock_wrap") and world.board.clock_start_us:
            raise ConfigError(f"{world.path}: clock_wrap and [board] clock_start_us = {world.board.clock_start_us} "
                              f"both set the board clock's start; name one")
        self.board_clock_start_us = clock_start_for(faults, world.board.clock_start_us)
        self.now_us = 0
        self._fault_counts: dict[str, dict[str, int]] = {f.name: {} for f in faults}
        self._held_thrust_n: dict[str, float] = {}  # stuck_thruster without thrust_n: the thrust it stuck at
        self._commanded_n = np.zeros(world.plant_vehicle.n_thrusters)
        # Starts and ends of the windowed faults, in time order: logged, and the plant's (a stuck
        # thruster, a gust) end a plant segment there.
        windowed = of_kind(faults, *LINK_KINDS, "positioning_dropout", "stuck_thruster", "current_gust")
        self._fault_edges = deque(sorted([(f.start_us, 0, i, f) for i, f in enumerate(windowed)]
                                         + [(f.end_us, 1, i, f) for i, f in enumerate(windowed)
                                            if f.end_us is not None], key=lambda e: e[:3]))
        self._dropouts = of_kind(faults, "positioning_dropout")
        self._stuck = of_kind(faults, "stuck_thruster")
        self._gusts = of_kind(faults, "current_gust")
        config = world.board_config(link)
        self.pwm_monitor = PwmLimitMonitor(config)
        self.plant = Plant(world.plant_vehicle, CYCLE_US * 1e-6, world.plant_substeps)
        self.plant_state = self.plant.initial(world.start_state)
        self._target_n = np.zeros(world.plant_vehicle.n_thrusters)
        self.pwm_us: tuple[int, ...] = ()
        tx_free = None
        if isinstance(self._down, SerialLine):
            tx_free = lambda now_us: self._down.tx_free(now_us, world.line.tx_buffer_bytes)  # noqa: E731
        if external_positioning and self.mode is not Mode.REALTIME:
            raise ConfigError("an external positioning source runs on its own clock, the wall's: it needs realtime "
                              "mode (lockstep's simulated time is not its time)")
        # An external board takes its fixes decoded over the plant link (POSE, OBSTACLE_FIX).
        self.positioning_feed = ("external" if external_positioning else
                                 "samples" if self.external else world.positioning.feed)
        self.positioning_link: PositioningLink | None = None
        if self.positioning_feed != "samples":
            self.positioning_link = PositioningLink(world, external=external_positioning)
        self.hal = EmulatedHal(config, self.board_clock_start_us, self._board_transmit, self._drive_pwm, tx_free,
                               self.positioning_link)
        self._external_board = external_board
        self.firmware = self._boot_firmware()  # drives the outputs neutral through _drive_pwm
        self.positioning = PositioningSystem(world.positioning, world.obstacles, world.obstacle_timeline, world.seed)
        self.imu = Imu(world.imu, world.seed)
        self.started = False
        self.ticks = 0  # boundaries processed; the next is at ticks * CYCLE_US
        self._next_pose_us = 0
        self._next_obstacles_us = 0 if world.obstacles else NEVER
        # The board reads its AHRS at its tick: samples are phased with the board's cycle, so the
        # newest is `latency_ms` old at every boundary (docs/FIL.md, "positioning system and IMU").
        self._next_imu_us = (-self.imu.latency_us) % self.imu.period_us
        self._resets = deque(sorted(((f.start_us, f) for f in of_kind(faults, "board_reset")), key=lambda r: r[0]))
        self._arrivals: deque[int] = deque()  # sim times at which host bytes reach the board
        self._last_delivery_us = 0
        self._outbox: deque[tuple[int, Any]] = deque()  # (arrival at the host, unit)
        self._board_out = make_port(link, spec.HOST)  # what the board transmits, decoded
        self._host_sees = make_port(link, spec.HOST) if self._down is not None else None
        # What the host sent, before the line (an external board's host input is its notices).
        self._host_raw = None if self.external else make_port(link, spec.BOARD)
        # The current lockstep window: since the last boundary processed.
        self._window_input: list[Any] = []
        self._partial_waived = False
        self._state_sent_us: int | None = None  # board time of the STATE sent in this window
        self._state_reached: tuple[int, int] | None = None  # (board time, sim arrival at the host)
        self._answered = False
        # Per-record accumulators and monitors.
        self._states_in_record = 0
        self._applied_in_record: list[int] = []  # latencies of the commands applied since the last record
        self._cmds_in_record = 0
        self.latencies_us = bounded_us()       # the applied commands' ages
        self.tick_lateness_us = bounded_us()   # realtime: how late each boundary was ticked
        self._seen = (self.firmware.mode, self.firmware.failsafe_reason, self.firmware.handshake)
        self._cmds_applied = 0
        # The host's fate.
        self._lost: tuple[str, str, str] | None = None  # (reason, detail, board mode at the loss)
        self._lost_at_us: int | None = None
        self._neutral_since_loss_us: int | None = None
        self._last_command_board_us: int | None = None
        self._board_failure: str | None = None
        # Realtime, an external board: its clock against simulated time, and the host's traffic.
        self._board_offsets: deque[int] = deque(maxlen=BOARD_OFFSET_WINDOW)
        self._board_clock = Unwrapper(0)   # the latest report's board time, unwrapped
        self._board_cycle0 = 0
        self._host_rx_consumed = 0
        self.host_heard_us = 0
        """Realtime, an external board: simulated time at which the board last read host bytes."""
        self._last_cycle_counters: dict[str, Any] | None = None
        self._counters_before_return: dict[str, Any] | None = None

    def _boot_firmware(self) -> Firmware:
        """The firmware as the board boots it: its positioning input is the MAVLink parser on the
        positioning UART, or the HAL's samples (the world's [sensors.positioning] feed); or the
        external board."""
        if self._external_board is not None:
            return self._external_board(self.hal, self.world.board_config(self.link_kind))
        if self.positioning_link is None:
            return Firmware(self.hal)
        self.positioning_input_parser = MavlinkPositioning(self.hal, dialect())
        return Firmware(self.hal, self.positioning_input_parser)

    # ------------------------------------------------------------------ input and output

    def host_input(self, units: list[Any], now_us: int | None = None) -> None:
        """Bytes chunks (serial) or (id, data) frames (CAN; id -1 for a frame that is not a
        standard data frame) the host sent. Lockstep: received during the current window (the
        clock starts with the first call). Realtime: received at `now_us`."""
        if not units:
            return
        if not self.started:
            self.started = True
            self._event("clock_started", "the host's first bytes arrived: simulated time 0")
        if self.external:
            self._notices_input(units)
            return
        for unit in units:
            for received in self._host_raw.feed(unit, self.now_us if now_us is None else now_us):
                message = received.message
                if (message.ID == COMMAND_ID and self._state_reached is not None
                        and message.state_time_us == self._state_reached[0]):
                    self._answered = True
        if self.mode is Mode.REALTIME:
            if now_us is None:
                raise ValueError("realtime host input needs its arrival time")
            # As in lockstep, time 0 is when the host's first bytes reach the board.
            self._from_host(units, now_us, now_us, on_time=self.ticks == 0)
        else:
            self._window_input += units

    def _notices_input(self, notices: list[Any]) -> None:
        """Lockstep, an external board: RX_FRAME notices of the host frames it holds. A full
        receive buffer (msg_id 0) holds back the host's later frames, the answer among them, until
        a tick reads up to its count: the window's frames so far are delivered now, at the time
        they would be anyway, and the board ticks there."""
        self._window_input += notices
        for notice in notices:
            if (notice.msg_id == COMMAND_ID and self._state_reached is not None
                    and notice.state_time_us == self._state_reached[0]):
                self._answered = True
        if notices[-1].msg_id == 0 and self.ticks and self.wait_for == "answer":
            deliver_us = self._deliver_window()
            self._advance_to(deliver_us)

    def await_board(self) -> bool:
        """Realtime, an external board, before the start: take what the board reported. Its first
        cycle after the host's handshake starts the clock (simulated time 0 at that cycle's board
        time, as the host's first bytes start it with the stub); True once started."""
        for tick in self.firmware.serve():
            if not self.started and tick.cycle and self.firmware.handshake is not Handshake.NONE:
                self.started = True   # (_board_ticked sets the board clock's offset)
                self._board_cycle0 = tick.cycles
                self._host_rx_consumed = tick.rx_consumed
                self._event("clock_started", "the board's first cycle after the host's handshake: simulated time 0")
            if self.started:
                self._board_ticked(tick, 0)
        return self.started

    def positioning_input(self, data: bytes, now_us: int) -> None:
        """Realtime, external positioning: bytes the real positioning system sent, arrived at now_us."""
        self.positioning_link.external_input(data, now_us)

    def take_positioning_output(self) -> list[bytes]:
        """External positioning: what the board wrote to its positioning UART since the last call."""
        return self.positioning_link.take_external_output()

    def take_output(self, now_us: int | None = None) -> list[Any]:
        """Units for the host: everything (lockstep), or what has arrived by `now_us` (realtime)."""
        out = []
        while self._outbox and (now_us is None or self._outbox[0][0] <= now_us):
            out.append(self._outbox.popleft()[1])
        return out

    @property
    def wait_for(self) -> str | None:
        """Lockstep: what must come from the host before `step()` (see the module docstring)."""
        if not self.started:
            return "connect"
        if self._lost is not None:
            return None
        if self._window_input and self._host_partial and not self._partial_waived:
            return "rest"
        if self._state_reached is not None and not self._answered:
            return "answer"
        if (self.ticks and self.firmware.handshake is not Handshake.OK and not self._arrivals
                and not self._window_input):
            return "bytes"
        return None

    @property
    def _host_partial(self) -> bool:
        """The host's bytes so far end inside a message (a read cut its write): more must come."""
        raw = self._host_raw
        if raw is None:  # notices are whole frames
            return False
        return bool(raw.decoder.pending if self.link_kind is LinkKind.SERIAL else raw.reassembler.pending)

    def waive_partial(self) -> None:
        """The driver's grace for the rest of a message ran out: go on without it (the firmware
        will count it cut short)."""
        self._partial_waived = True
        self._event("host_partial", "the host's write ended inside a message and the rest never came")

    @property
    def awaited_state_us(self) -> int | None:
        """Board time of the STATE whose answer `wait_for == "answer"` waits for."""
        return self._state_reached[0] if self._state_reached is not None else None

    def step(self) -> None:
        """Lockstep: hand over the window's host input and run to the next boundary, inclusive."""
        if not self.started:
            raise RuntimeError("the clock starts with the host's first bytes (host_input)")
        self._partial_waived = False
        self._deliver_window()
        self._advance_to(self.ticks * CYCLE_US)

    def _deliver_window(self) -> int:
        """Lockstep: the window's host input reaches the board (or enters the line); returns when."""
        t_k = (self.ticks - 1) * CYCLE_US
        units, self._window_input = self._window_input, []
        if not units:
            return self.now_us
        if self.ticks == 0:
            # Simulated time 0 is when the host's first bytes reach the board: their trip
            # over the line (counted, damaged or not) happened before the world started.
            return self._from_host(units, 0, 0, on_time=True)
        if self._state_reached is not None:
            arrival_at_host = self._state_reached[1]
            return self._from_host(units, t_k + self.command_latency_us,
                                   arrival_at_host + self.world.lockstep.host_compute_us)
        return self._from_host(units, t_k + CYCLE_US, t_k)

    def advance(self, now_us: int) -> None:
        """Realtime: run everything due by `now_us` (wall-clock time since the start)."""
        if now_us < self.now_us:
            raise ValueError(f"time runs forward: {now_us} us after {self.now_us} us")
        self._advance_to(now_us)

    def next_event_us(self) -> int:
        """Realtime: when something is next due (a boundary, bytes reaching the board or the host)."""
        if self.external:   # the board ticks itself: the samples' measurements and arrivals
            queues = (self.hal.imu, self.hal.poses, self.hal.obstacle_fixes)
            due = [self._next_imu_us, self._next_pose_us, self._next_obstacles_us]
            due += [t for t in (q.next_arrival_us() for q in queues) if t is not None]
        else:
            due = [self._boundary_due_us() if self.mode is Mode.REALTIME else self.ticks * CYCLE_US]
        if self._arrivals:
            due.append(self._arrivals[0])
        if self.positioning_link is not None:
            due.append(self.positioning_link.next_event_us())
        if self._outbox:
            due.append(self._outbox[0][0])
        return min(due)

    def _from_host(self, units: list[Any], deliver_us: int, send_us: int, on_time: bool = False) -> int:
        """The host's units reach the board at `deliver_us` (no line model), or enter the line at
        `send_us` (`on_time`: and arrive at `deliver_us` all the same). Deliveries never overtake
        each other: a byte stream keeps its order. Returns the delivery time."""
        if self.link_kind is LinkKind.SERIAL and not self.external:
            data = b"".join(units)
            if self._up is not None:
                arrival_us, data = self._up.send(data, send_us)
                deliver_us = deliver_us if on_time else arrival_us
                if not data:
                    return deliver_us
            units = [data]
        elif self._up is not None:   # CAN with faults: every frame crosses the bus by itself
            delivered_us = deliver_us
            for unit in units:
                arrival_us, frame = self._up.send(unit, send_us)
                if frame is not None:
                    delivered_us = self._deliver([frame], deliver_us if on_time else arrival_us)
            return delivered_us
        return self._deliver(units, deliver_us)

    def _deliver(self, units: list[Any], deliver_us: int) -> int:
        deliver_us = max(deliver_us, self._last_delivery_us, self.now_us)
        queue = self.hal.uart_rx if self.link_kind is LinkKind.SERIAL else self.hal.can_rx
        for unit in units:
            queue.put(deliver_us, unit)
        self._last_delivery_us = deliver_us
        self._arrivals.append(deliver_us)
        return deliver_us

    def _board_transmit(self, unit: Any, now_us: int) -> None:
        """HAL sink: a frame (serial bytes) or a CAN frame the firmware hands to its link."""
        for received in self._board_out.feed(unit, now_us):
            if received.message.ID == HELLO_ID:
                self._board_out.reset_rx_sequence()  # as the host does at a board HELLO (HOST-HS-4)
            if received.message.ID == STATE_ID:
                self._state_sent_us = received.message.board_time_us
                self._states_in_record += 1
                if self._host_sees is None:
                    self._state_reached = (received.message.board_time_us, now_us)
        if self._down is None:
            self._outbox.append((now_us, unit))
            return
        arrival_us, data = self._down.send(unit, now_us)
        if not data:
            return
        self._outbox.append((arrival_us, data))
        for received in self._host_sees.feed(data, arrival_us):
            if received.message.ID == HELLO_ID:
                self._host_sees.reset_rx_sequence()
            if (received.message.ID == STATE_ID and received.message.board_time_us == self._state_sent_us
                    and received.seq_event not in (SeqEvent.DUPLICATE, SeqEvent.REORDERED)):
                self._state_reached = (received.message.board_time_us, arrival_us)

    def _drive_pwm(self, pulses_us: tuple[int, ...], now_us: int) -> None:
        """HAL sink: new pulse widths; the thrusters follow through the forward T200 map."""
        self.pwm_us = pulses_us
        thrust = pwm_to_thrust(np.asarray(pulses_us, dtype=float))
        self.pwm_monitor.check(pulses_us, thrust)
        self._commanded_n = thrust
        self._set_target()

    def _set_target(self) -> None:
        """The thrusters' target: what the PWM outputs command, but a stuck thruster's."""
        target = self.plant.saturate(self._commanded_n)
        for f in self._stuck:
            if f.active(self.now_us) and f.name in self._held_thrust_n:
                target[f.params.thruster] = self._held_thrust_n[f.name]
        self._target_n = target

    # ------------------------------------------------------------------ faults

    def _count(self, fault: Fault, what: str, n: int = 1) -> None:
        counts = self._fault_counts[fault.name]
        counts[what] = counts.get(what, 0) + n

    def _fault_edges_due(self, t_us: int) -> None:
        """Windowed faults starting or ending at t: logged; a stuck thruster or a gust acts."""
        changed = False
        while self._fault_edges and self._fault_edges[0][0] <= t_us:
            _, ending, _, fault = self._fault_edges.popleft()
            if fault.kind == "stuck_thruster":
                changed = True
                if not ending:
                    k = fault.params.thruster
                    held = self.plant_state.thrust_n[k] if fault.params.thrust_n is None else fault.params.thrust_n
                    self._held_thrust_n[fault.name] = float(np.clip(held, *self.plant.thrust_range_n))
                else:
                    self._held_thrust_n.pop(fault.name, None)
            self._fault_event(fault, "fault_end" if ending else "fault_start")
        if changed:
            self._set_target()

    def _fault_event(self, fault: Fault, event: str) -> None:
        extra = {"fault": fault.describe()}
        if event == "fault_end":
            extra["counts"] = self.fault_counts().get(fault.name, {})
        if fault.name in self._held_thrust_n:
            extra["held_thrust_n"] = self._held_thrust_n[fault.name]
        self._event(event, f"{fault.kind} ({fault.name})", **extra)

    def fault_counts(self) -> dict[str, dict[str, int]]:
        """What each fault did so far (by its name): the core's counts and the lines'."""
        counts = {name: dict(c) for name, c in self._fault_counts.items()}
        for line in (self._up, self._down):
            if line is not None:
                for name, c in line.fault_counts.items():
                    for k, v in c.items():
                        counts[name][k] = max(counts[name].get(k, 0), v) if k == "max_added_us" else \
                            counts[name].get(k, 0) + v
        return counts

    def fault_report(self) -> list[dict[str, Any]]:
        """Every fault of the world with what it did: the footer's `faults`."""
        counts = self.fault_counts()
        return [{**f.describe(), "counts": counts[f.name]} for f in self.world.faults]

    # ------------------------------------------------------------------ simulated time

    def _advance_to(self, t_end: int) -> None:
        realtime = self.mode is Mode.REALTIME
        link = self.positioning_link
        positioning_arrived = False  # realtime: positioning bytes arrived, the firmware ticks when processed
        while True:
            t = min(self._next_pose_us, self._next_obstacles_us, self._next_imu_us)
            if self._arrivals:
                t = min(t, self._arrivals[0])
            if link is not None:
                t = min(t, link.next_event_us())
            if self._fault_edges:
                t = min(t, self._fault_edges[0][0])
            if not realtime:
                t = min(t, self.ticks * CYCLE_US)
            if t > t_end:
                break
            self._integrate_to(t)
            self._fault_edges_due(t)
            self._sample_sensors(t)
            arrived = False
            while self._arrivals and self._arrivals[0] <= t:
                self._arrivals.popleft()
                arrived = True
            if link is not None:
                # Positioning bytes are input too: the firmware ticks when they arrive, so the
                # board dates a TIMESYNC answer by its arrival, as a UART interrupt would (in
                # realtime when it gets to them, as it ticks a late boundary).
                link.run_due(t)
                if link.arrived(t):
                    arrived |= not realtime
                    positioning_arrived |= realtime
            boundary = not realtime and t == self.ticks * CYCLE_US
            if boundary:
                self._open_window()
                self._reset_if_due(t)
            if arrived or boundary:
                self._tick_firmware(t)
            if boundary and self.external and self.firmware.handshake is Handshake.OK:
                # The board sends STATE at every cycle boundary once handshaken (BOARD-SCHED-1),
                # on its own host link: the emulator knows it by the board's mode after the tick.
                self._state_sent_us = self.hal.board_time(t)
                self._state_reached = (self._state_sent_us, t)
                self._states_in_record += 1
            if boundary:
                self._close_boundary(t, t)
        self._integrate_to(t_end)
        if realtime and self.external:
            self._serve_board(t_end)
        elif realtime and self._boundary_due_us() <= t_end:
            self._reset_if_due(t_end)
            self._tick_firmware(t_end)   # the cycle it runs is recorded
        elif positioning_arrived:
            self._tick_firmware(t_end)

    def _integrate_to(self, t_us: int) -> None:
        state = self.plant_state
        if t_us > state.time_us:
            env = self.world.environment
            current = env.current_at(state.t_s)
            for gust in self._gusts:   # constant over the segment: segments end at a gust's edges
                if gust.active(state.time_us):
                    current = np.asarray(current, dtype=float) + gust.params.current_ned_mps
            self.plant_state = self.plant.advance(state, t_us - state.time_us, self._target_n,
                                                  current, env.disturbance_body)
        self.now_us = max(self.now_us, t_us)

    def _sample_sensors(self, t_us: int) -> None:
        x = self.plant_state.x
        board_us = self.hal.board_time(t_us)
        p, link = self.positioning, self.positioning_link
        dropout = next((f for f in self._dropouts if f.active(t_us)), None)
        if dropout is not None:   # the system has lost track: no fix is measured, of anything
            if t_us == self._next_pose_us:
                self._count(dropout, "pose_fixes_dropped")
                self._next_pose_us += p.period_us
            if t_us == self._next_obstacles_us:
                self._count(dropout, "obstacle_fix_rounds_dropped")
                self._next_obstacles_us += p.obstacle_period_us
        if t_us == self._next_pose_us:
            if link is None:
                self.hal.poses.put(t_us + p.latency_us, p.pose(x, board_us))
            elif not link.external:
                link.measured_pose(t_us, p.attitude_pose(x))
            self._next_pose_us += p.period_us
        if t_us == self._next_obstacles_us:
            if link is None:
                for fix in p.obstacles(t_us, board_us):
                    self.hal.obstacle_fixes.put(t_us + p.latency_us, fix)
            elif not link.external:
                link.measured_obstacles(t_us, p.obstacles(t_us, board_us))
            self._next_obstacles_us += p.obstacle_period_us
        if t_us == self._next_imu_us:
            self.hal.imu.put(t_us + self.imu.latency_us, self.imu.sample(x, board_us))
            self._next_imu_us += self.imu.period_us

    def _tick_firmware(self, t_us: int) -> None:
        fw = self.firmware
        self.hal.now_us = t_us
        realtime = self.mode is Mode.REALTIME   # (lockstep records at its boundaries)
        if realtime:
            due_us, booted, skipped = fw.next_cycle_us, fw.booted, fw.counters.cycles_skipped
        fw.tick(self.hal.micros())
        self._after_tick()
        if realtime and fw.next_cycle_us != due_us:
            # Realtime: it ran a cycle, at a boundary or at input, on its own grid (which restarts
            # after a skip, BOARD-CLK-2): recorded with its lateness after the boundary it is.
            skipped = fw.counters.cycles_skipped - skipped
            late_us = diff_u32(self.hal.micros(), due_us) - skipped * CYCLE_US if booted else 0
            self._close_boundary((self.ticks + skipped) * CYCLE_US, t_us, late_us=late_us)

    def _boundary_due_us(self) -> int:
        """Realtime, the in-process firmware: simulated time of its next cycle boundary, on its own
        grid (a driver on a nominal 10 ms grid of its own ticked between the firmware's
        boundaries after a skip, and hid how late they were); before it boots, the nominal one."""
        fw = self.firmware
        if not fw.booted:
            return self.ticks * CYCLE_US
        return self.now_us + diff_u32(fw.next_cycle_us, self.hal.board_time(self.now_us))

    def _serve_board(self, t_us: int) -> None:
        """Realtime, an external board: the samples arrived by t leave, what it reported is applied."""
        self.hal.now_us = t_us
        for tick in self.firmware.serve():
            self._board_ticked(tick, t_us)

    def _board_ticked(self, tick: Any, t_us: int) -> None:
        """A tick the external board reported, seen at t: its clock's offset, the host's traffic,
        and for a cycle the record (its STATE sent once handshaken, BOARD-SCHED-1)."""
        b = tick.board_time_us
        unwrapped = self._board_clock.newest(b)
        self._board_offsets.append(unwrapped - t_us)
        self.hal.clock_start_us = (b - unwrapped + max(self._board_offsets)) & 0xFFFF_FFFF
        if tick.rx_consumed != self._host_rx_consumed:
            if self._lost is not None and self._counters_before_return is None:
                # A new host, if it is one: the board's counters before it read its first bytes
                # (the last cycle's; this tick's, a cycle's or not, may hold them already).
                self._counters_before_return = self._last_cycle_counters
            self._host_rx_consumed = tick.rx_consumed
            self.host_heard_us = t_us
        self._after_tick()
        if tick.cycle:
            if self.firmware.handshake is Handshake.OK:
                self._states_in_record += 1
            record = self._close_boundary((tick.cycles - self._board_cycle0) * CYCLE_US, t_us, board_time_us=b,
                                          late_us=tick.late_us)
            self._last_cycle_counters = record["counters"]

    def _after_tick(self) -> None:
        """What a tick did: the commands it applied (their ages), its mode and handshake changes."""
        fw = self.firmware
        if fw.counters.cmds_applied != self._cmds_applied:
            self._cmds_in_record += fw.counters.cmds_applied - self._cmds_applied
            self._cmds_applied = fw.counters.cmds_applied
            command = fw.last_command
            # A mode change later in the same tick (a HELLO while armed, a DISARM) clears the
            # applied command before we see it: it was applied and counted, its age is gone.
            if command is not None:
                self._applied_in_record.append(command.age_us)
                self.latencies_us.add(command.age_us)
                self._last_command_board_us = command.applied_us
        seen = (fw.mode, fw.failsafe_reason, fw.handshake)
        if seen != self._seen:
            if seen[2] != self._seen[2]:
                detail = f"handshake {fw.handshake.value}" + (f": {fw.peer_problem}" if fw.peer_problem else "")
                self._event("handshake", detail)
            if seen[:2] != self._seen[:2]:
                reason = f" ({fw.failsafe_reason.name})" if fw.mode == spec.Mode.FAILSAFE else ""
                self._event("mode", f"{fw.mode.name}{reason}")
            self._seen = seen

    def _close_boundary(self, nominal_us: int, tick_us: int, board_time_us: int | None = None,
                        late_us: int | None = None) -> dict[str, Any]:
        """A cycle boundary was ticked: record it, and open the next lockstep window. An external
        board in realtime says its tick's board time and lateness (on its grid, in its clock)."""
        skipped = nominal_us // CYCLE_US - self.ticks
        self.ticks = nominal_us // CYCLE_US + 1
        late_us = tick_us - nominal_us if late_us is None else late_us
        if self.mode is Mode.REALTIME:
            self.tick_lateness_us.add(late_us)
        if self._lost is not None and self._neutral_since_loss_us is None and self.firmware.mode != spec.Mode.ARMED:
            self._neutral_since_loss_us = tick_us
            self._event("outputs_neutral", "the board drives every output neutral without its host")
        record = self._tick_record(nominal_us, tick_us, skipped, board_time_us, late_us)
        self._on_record(record)
        self._states_in_record = 0
        self._applied_in_record = []
        self._cmds_in_record = 0
        return record

    def _open_window(self) -> None:
        """Lockstep: the boundary about to be ticked opens a new window (its STATE, its answer)."""
        self._state_sent_us = None
        self._state_reached = None
        self._answered = False

    def _reset_if_due(self, t_us: int) -> None:
        if self._resets and self._resets[0][0] <= t_us:
            _, fault = self._resets.popleft()
            self._count(fault, "resets")
            self._fault_event(fault, "fault_start")
            self.reset_board()

    def reset_board(self, clock_start_us: int = 0) -> None:
        """The board restarts (a [faults] board_reset_s, a watchdog reset, a brown-out): the
        firmware boots afresh (counters, sessions and queues gone, outputs neutral), what it had
        received is lost, and its clock restarts at `clock_start_us`. The world goes on: the
        plant, the obstacles and the sensors do not notice."""
        hal = self.hal
        # The old boot's last counters, for the summary's accounting per boot (the new boot's
        # start at 0): also what it received since its last tick record.
        final = {"firmware": dict(vars(self.firmware.counters)), "link": vars(self.firmware.link_counters())}
        discarded = self._discard_received()
        hal.clock_start_us = (clock_start_us - self.now_us) & 0xFFFF_FFFF
        for queue in (hal.imu, hal.poses, hal.obstacle_fixes):  # stamped with the old clock
            queue.clear()
        while hal.pos_uart_rx.pop(self.now_us) is not None:    # the positioning UART's buffer too
            pass
        hal.discard_partial()
        self.firmware = self._boot_firmware()
        self._cmds_applied = 0
        self._seen = (self.firmware.mode, self.firmware.failsafe_reason, self.firmware.handshake)
        self._event("board_reset", f"the board restarted; its clock restarts at {clock_start_us} us",
                    counters=final, rx_discarded=discarded)

    def _discard_received(self) -> dict[str, int]:
        """What the board had received and not yet handled is gone with its buffers (bytes still
        on the line arrive at the new firmware): the HAL's queues, the part a bounded read left,
        the old firmware's unfinished frame. Counted by putting it through the old firmware's own
        port once more: `frames` whole messages lost, `partial` the unfinished one (0 or 1)."""
        hal, port = self.hal, self.firmware.host_port
        hal.now_us = self.now_us
        before = port.counters()
        if self.link_kind is LinkKind.SERIAL:
            port.feed(hal.uart_read(1 << 30), hal.micros())   # every chunk that has arrived, the partial too
            port.decoder.flush()
        else:
            while (frame := hal.can_rx.pop(self.now_us)) is not None:
                port.feed(frame, hal.micros())
            port.poll((hal.micros() + 10 * 1_000_000) & 0xFFFF_FFFF)   # an unfinished message expires
        after = port.counters()
        unfinished = sum(getattr(after, k) - getattr(before, k) for k in ("truncated", "incomplete", "timeout"))
        return {"frames": after.messages_rx - before.messages_rx, "partial": unfinished}

    # ------------------------------------------------------------------ the host's fate

    def host_lost(self, reason: str, detail: str) -> None:
        """The driver's news: the host has gone ("host_gone": the link closed) or is silent
        ("host_silent": nothing for the grace period). The board runs on by itself (its
        watchdogs act in simulated time) until `settled`."""
        if self._lost is not None:
            return
        self._lost = (reason, detail, self.firmware.mode.name)
        self._lost_at_us = self.now_us
        self._window_input = []
        self._event(reason, detail)

    def host_returned(self) -> None:
        """A new host opened the link after the last one was lost (a restarted host process): the
        board, which ran on alone, talks to it. Logged with every counter as of now, so the run's
        summary reconciles the new host's frames against what the board counted since."""
        if self._lost is None:
            return
        counters = self._counters_before_return or self._counters()
        self._lost = self._lost_at_us = self._neutral_since_loss_us = self._counters_before_return = None
        self._event("host_returned", "a new host opened the link", counters=counters)

    def board_failed(self, detail: str) -> None:
        """The driver's news: the external board is gone, silent, restarted or refused a tick.
        The run ends here (nothing drives the plant any more)."""
        if self._board_failure is None:
            self._board_failure = detail
            self._event("board_failed", detail)

    @property
    def host_is_lost(self) -> bool:
        return self._lost is not None

    @property
    def settled(self) -> bool:
        """The host is lost and the board has nothing left to do without it."""
        if self._lost is None:
            return False
        if self._lost[2] != spec.Mode.ARMED.name:
            return True
        return self._neutral_since_loss_us is not None or self.now_us - self._lost_at_us >= FREE_RUN_LIMIT_US

    def outcome(self) -> Outcome:
        """How the run ended, from the host's fate and the board's state when it came."""
        if self._board_failure is not None:
            return Outcome(False, "board_failed", f"board ({self.firmware_name}): {self._board_failure}", "board")
        if self._lost is None:
            return Outcome(True, "running", "the run has not ended")
        reason, detail, mode = self._lost
        fw = self.firmware
        if reason == "link_error":
            return Outcome(False, reason, f"link: {detail}", "link")
        if reason == "host_gone" and fw.handshake is Handshake.INCOMPATIBLE:
            return Outcome(False, "host_incompatible", f"host: refused at the handshake ({fw.peer_problem}); {detail}",
                           "host")
        if reason == "host_gone" and mode == spec.Mode.DISARMED.name:
            return Outcome(True, "host_left", f"the host disarmed and left ({detail})")
        if reason == "host_silent" and self.external and mode == spec.Mode.DISARMED.name:
            # The host link is the board's own: the emulator cannot see it close, only go quiet.
            return Outcome(True, "host_left", f"the host disarmed and went quiet ({detail})")
        if mode == spec.Mode.ARMED.name:
            return Outcome(False, reason, f"host: {detail} while the board was ARMED; {self._neutral_report()}", "host")
        state = f"FAILSAFE({fw.failsafe_reason.name})" if mode == spec.Mode.FAILSAFE.name else mode
        return Outcome(False, reason, f"host: {detail}; the board was {state}", "host")

    def _neutral_report(self) -> str:
        if self._neutral_since_loss_us is None:
            return "the board was still ARMED when the emulator gave up waiting for its watchdog"
        fw = self.firmware
        after = ""
        if self._last_command_board_us is not None:
            gap_us = (self.hal.board_time(self._neutral_since_loss_us) - self._last_command_board_us) & 0xFFFF_FFFF
            after = f" {gap_us / 1000:g} ms after the last command"
        return f"the board went FAILSAFE({fw.failsafe_reason.name}) and drove every output neutral{after}"

    def stop(self, why: str) -> None:
        """The emulator itself ends (a signal): the outputs go neutral as a board's do when its
        timers stop, and the event is recorded."""
        neutral = (self.firmware.config.pwm_neutral_us,) * spec.N_THRUSTERS
        if self.pwm_us != neutral:
            self._drive_pwm(neutral, self.now_us)
        self._event("stopped", why)

    # ------------------------------------------------------------------ records

    def _event(self, name: str, detail: str, **extra: Any) -> None:
        self._on_record({"record": "event", "sim_time_us": self.now_us,
                         "board_time_us": self.hal.board_time(self.now_us), "event": name, "detail": detail, **extra})

    def header_record(self, provenance: dict[str, Any]) -> dict[str, Any]:
        """The log's first record: `provenance` (software, git, link: the edge's) and this run's set-up."""
        w = self.world
        return {
            "record": "header", "side": "emulator", **provenance,
            "wire_version": spec.WIRE_VERSION, "schema_hash": f"0x{spec.SCHEMA_HASH:08X}",
            "firmware": self.firmware_name,
            "firmware_version": ".".join(map(str, self.firmware.config.software_version)),
            "scenario": {"name": w.name, "path": str(w.path), "sha256": w.source_sha256},
            "seed": w.seed, "mode": self.mode.value, "link_kind": self.link_kind.value, "link_rate": self.link_rate,
            "cycle_us": CYCLE_US, "command_latency_us": self.command_latency_us,
            "host_compute_us": w.lockstep.host_compute_us, "line_model": self._up is not None,
            "board_clock_start_us": self.board_clock_start_us,
            "faults": [f.describe() for f in w.faults],
            "thrust_limits_n": list(self.pwm_monitor.limits_n),
            "sensors": {"positioning": dataclasses.asdict(w.positioning), "imu": dataclasses.asdict(w.imu),
                        "positioning_line": dataclasses.asdict(w.positioning_line)},
            "positioning_feed": self.positioning_feed,
            "line": dataclasses.asdict(w.line), "board": dataclasses.asdict(w.board),
            "estimator": dataclasses.asdict(w.estimator),
            "obstacles": [o.name for o in w.obstacles],
            "hull": {"half_extents_m": list(w.plant_vehicle.hull.half_extents_m),
                     "center_m": list(w.plant_vehicle.hull.center_m)},
        }

    def _counters(self, final: bool = False) -> dict[str, Any]:
        # vars() of these flat dataclasses: dataclasses.asdict's deep copy cost 0.5 ms a tick.
        counters = {"firmware": dict(vars(self.firmware.counters)), "link": vars(self.firmware.link_counters())}
        if self.external:
            counters.update(self.firmware.extra_counters(final))
        else:
            counters["host_raw"] = vars(self._host_raw.counters())
        if self._up is not None:
            counters["line_host_to_board"] = dict(vars(self._up.counters))
            counters["line_board_to_host"] = dict(vars(self._down.counters))
        if self.positioning_link is not None:
            counters["positioning_input"] = dict(vars(self.positioning_input_parser.counters))
            counters.update(self.positioning_link.counters())
        return counters

    def _tick_record(self, nominal_us: int, tick_us: int, skipped: int, board_time_us: int | None,
                     late_us: int) -> dict[str, Any]:
        fw, state = self.firmware, self.plant_state
        e = fw.estimate
        snapshot = self.world.obstacle_timeline(tick_us * 1e-6)
        record = {
            "record": "tick", "tick": nominal_us // CYCLE_US, "sim_time_us": tick_us,
            "board_time_us": self.hal.board_time(tick_us) if board_time_us is None else board_time_us,
            "x": state.x.tolist(), "pwm_us": list(self.pwm_us), "thrust_n": state.thrust_n.tolist(),
            "mode": fw.mode.name, "failsafe_reason": fw.failsafe_reason.name, "handshake": fw.handshake.value,
            "state_sent": self._states_in_record > 0,
            "flags": int(fw.flags) if self._states_in_record and fw.flags is not None else None,
            # An external board's estimate goes to the host only (STATE): not in this log.
            "estimate": None if e is None else [e.x, e.y, e.z, e.phi, e.theta, e.psi, e.u, e.v, e.w, e.p, e.q, e.r],
            "estimate_valid": None if e is None else e.valid,
            "cmds_applied": self._cmds_in_record,
            "host_cycle": fw.last_command.host_cycle if fw.last_command is not None else None,
            "cmd_latency_us": self._applied_in_record[-1] if self._applied_in_record else None,
            "obstacles_m": snapshot.centers_m.tolist(),
            "pwm_limit_violations": self.pwm_monitor.violations,
            "counters": self._counters(),
        }
        if self.mode is Mode.REALTIME:
            record["tick_late_us"] = late_us
            record["ticks_skipped"] = skipped
        return record

    def footer_record(self, outcome: Outcome, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        """The log's last record: how the run ended, the final counters and the monitors."""
        monitors = {"pwm_limit_violations": self.pwm_monitor.violations,
                    "pwm_writes_checked": self.pwm_monitor.writes,
                    "cmd_latency_us": distribution(self.latencies_us)}
        if self.mode is Mode.REALTIME:
            monitors["tick_late_us"] = distribution(self.tick_lateness_us)
        return {"record": "footer", "ok": outcome.ok, "reason": outcome.reason, "side": outcome.side,
                "message": outcome.message, "ticks": self.ticks, "sim_time_us": self.now_us,
                "board_time_us": self.hal.board_time(self.now_us), "mode": self.firmware.mode.name,
                "failsafe_reason": self.firmware.failsafe_reason.name, "counters": self._counters(final=True),
                "monitors": monitors, "faults": self.fault_report(), **(extra or {})}


def _check_external(world: World, link: LinkKind, external_positioning: bool) -> None:
    """What an external board cannot do here: say so before anything starts."""
    problems = []
    if link is not LinkKind.SERIAL:
        problems.append("has a serial host link only (the C builds have no CAN controller)")
    if external_positioning:
        problems.append("takes its positioning fixes over the plant link, not from --positioning")
    if world.line.enabled:
        problems.append(f"has a real host link: {world.path} [line] enabled (a line model) cannot act on it")
    acting_on_the_board = [f.name for f in world.faults if f.kind not in EXTERNAL_BOARD_FAULT_KINDS]
    if acting_on_the_board:
        problems.append(f"takes only the plant's faults ({', '.join(EXTERNAL_BOARD_FAULT_KINDS)}): its links "
                        f"and clock are its own, out of the emulator's reach: {', '.join(acting_on_the_board)}")
    stock = BoardConfig(t200_table=world.board_config(link).t200_table)
    own = world.board_config(link)
    differ = [f.name for f in dataclasses.fields(BoardConfig) if getattr(own, f.name) != getattr(stock, f.name)
              and f.name not in ("link",)]
    if differ:
        problems.append(f"keeps its own config store (the built-in defaults): {world.path} sets "
                        f"{', '.join(differ)} differently ([board] / [estimator])")
    if problems:
        raise ConfigError("an external board " + "; ".join(problems))
