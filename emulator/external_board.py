"""The board's firmware on another processor: the C firmware's POSIX program, its STM32F405 image
under QEMU, or a real STM32F4 (emulator/board_process.py starts or opens each), driven over its
plant link (docs/FIRMWARE.md, "The plant link"), in the emulator's lockstep or in realtime on the
board's own clock.

`ExternalBoard` stands where the in-process firmware stub stands in the emulator core
(emulator/core.py): the core ticks it at the simulated times it would tick the stub, and it
forwards what the core's HAL holds for that tick over the plant link:

    the IMU, pose and obstacle samples that have arrived     -> IMU / POSE / OBSTACLE_FIX
    the host frames the core delivered by now (RX_FRAME notices, below)
                                                             -> TICK(board time, rx_horizon)
    OUTPUT (mode, handshake, the eight pulses) and COUNTERS  <- the board's answer

and drives the plant through the HAL's PWM sink with OUTPUT's pulses. The host talks to the
board on the board's own host link (its pty, or a real USART1); the emulator never sees those
bytes. It sees, for every complete host frame the board has received, an RX_FRAME notice
(message id, sequence number, and a command's state time and host cycle) with the running byte
count at its end: those notices are the core's host input (`BoardNotices` is the lockstep
driver's end for them), delivered at the simulated time the core would deliver the host's bytes
(t_k + L), and a TICK's rx_horizon is the count of the last one delivered. So simulated time is
the emulator's, the board reads each host frame at the simulated time the stub would, and a run
is deterministic.

In realtime (`realtime=True`) the board ticks itself: `serve()` sends the samples that have
arrived by the HAL's now and takes what the board reported since, each tick's OUTPUT (whose
pulses drive the plant at once) and, after every cycle's, COUNTERS; it yields the ticks as
`BoardTick`s, a cycle's with its lateness on the board's own 10 ms grid, which this class
follows as the firmware keeps it (a cycle more than a period late restarts the grid there,
BOARD-CLK-2). The RX_FRAME notices date the commands: the first OUTPUT whose rx_consumed
covers a command's end is the tick that read it.

What the plant link does not carry, the records leave empty: the board's state estimate and
STATE's flags go to the host only (the host's log has them), and why a host HELLO was refused.
The board's counters come with every lockstep OUTPUT and every realtime cycle's (COUNTERS), so
the summary's reconciliation per direction works as with the stub.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

from emulator.board_process import BoardGoneError, BoardLink
from firmware_stub import BoardConfig, Handshake, next_cycle
from protocol import plant_link, spec
from protocol.clock import diff_u32
from protocol.port import LinkCounters

U32 = 0xFFFF_FFFF
CYCLE_US = spec.CYCLE_MS * 1000
COMMAND_ID = spec.BY_NAME["THRUSTER_CMD"].id
HANDSHAKES = (Handshake.NONE, Handshake.OK, Handshake.INCOMPATIBLE)
"""OUTPUT's handshake byte: 0 none, 1 ok, 2 incompatible."""
FIRMWARE_COUNTERS = plant_link.COUNTER_NAMES[:15]
RESTARTED = "restarted (a second PLANT_HELLO): its state and counters are gone"
LINK_COUNTERS = tuple(f.name for f in dataclasses.fields(LinkCounters))
BOARD_COUNTERS = ("plant_rejects", "host_rx_overruns", "tick_cycles_last", "tick_cycles_max", "stack_used")


class BoardError(Exception):
    """The external board failed: gone, silent, incompatible or restarted."""


@dataclass(frozen=True)
class CommandSeen:
    """The command whose outputs are in effect, as far as the plant link tells: its RX_FRAME's
    host cycle and state time, and the board time of the tick that applied it."""

    host_cycle: int
    state_time_us: int
    applied_us: int
    age_us: int


@dataclass(frozen=True)
class BoardTick:
    """A realtime tick the board reported: its board time and host bytes read by then (OUTPUT);
    for a cycle (COUNTERS followed), the cycles since realtime began (skipped ones counted), how
    late it ran after its boundary on the board's grid, and the boundaries it skipped."""

    board_time_us: int
    rx_consumed: int
    cycle: bool
    cycles: int = 0
    late_us: int = 0
    skipped: int = 0


def check_hello(hello: Any) -> None:
    """The board on the plant link must speak this build's plant link and host link."""
    wanted = (plant_link.PLANT_LINK_VERSION, spec.WIRE_VERSION, spec.SCHEMA_HASH, plant_link.PLANT_HASH)
    got = (hello.plant_link_version, hello.wire_version, hello.schema_hash, hello.plant_hash)
    if got != wanted:
        names = ("plant link version", "wire version", "schema hash", "plant hash")
        diff = "; ".join(f"{n} {g:#x} (this build {w:#x})" for n, g, w in zip(names, got, wanted) if g != w)
        raise BoardError(f"incompatible board: {diff}; rebuild it from this checkout (make fw)")


class ExternalBoard:
    """The board over its plant link, shaped as the core reads a firmware_stub.Firmware
    (tick, mode, failsafe_reason, handshake, pwm_us, counters, link_counters, last_command,
    config). `reply_s`: wall-clock seconds the board gets to answer a TICK."""

    estimate = None  # STATE goes to the host only
    flags = None
    peer_problem = None

    def __init__(self, link: BoardLink, hal: Any, config: BoardConfig, *, realtime: bool = False,
                 reply_s: float = 5.0, boot_s: float = 10.0) -> None:
        self.link = link
        self.hal = hal
        self.realtime = realtime
        self.reply_s = reply_s
        try:
            hello = link.take("PLANT_HELLO", boot_s)
        except TimeoutError:
            raise BoardError(f"no PLANT_HELLO on the plant link within {boot_s:g} s (is the board running this "
                             "build's firmware, and was it reset after the emulator started?)") from None
        except BoardGoneError as err:
            raise BoardError(f"gone before it said hello: {err}") from None
        check_hello(hello)
        self.config = dataclasses.replace(config, software_version=(hello.sw_major, hello.sw_minor, hello.sw_patch))
        self.mode = spec.Mode.DISARMED
        self.failsafe_reason = spec.FailsafeReason.NONE
        self.handshake = Handshake.NONE
        self.pwm_us: tuple[int, ...] = ()
        self.last_command: CommandSeen | None = None
        self.counters = SimpleNamespace(**dict.fromkeys(FIRMWARE_COUNTERS, 0))
        self._link = LinkCounters()
        self._board = dict.fromkeys(BOARD_COUNTERS, 0)
        self._horizon = 0
        self._commands: list[Any] = []  # THRUSTER_CMD notices delivered, not yet read by a tick
        if realtime:
            self._pending: Any = None       # an OUTPUT whose COUNTERS may still come (a cycle's)
            self._newest_read: tuple[Any, int] = (None, 0)   # the newest command read since the last cycle, when
            self._next_cycle_us: int | None = None  # the board's next boundary, as its firmware keeps it
            self._cycles = 0
            self._heard_s: float | None = None   # silent until the host speaks: the core's start grace
            # The board's own clock from the host's first byte (so that it speaks when a host is
            # there), COUNTERS after every cycle's OUTPUT.
            try:
                link.plant_send("TICK", timeout_s=reply_s, board_time_us=0, rx_horizon=0,
                                flags=plant_link.TICK_START_REALTIME | plant_link.TICK_AWAIT_HOST
                                | plant_link.TICK_REPORT_COUNTERS)
            except (TimeoutError, BoardGoneError) as err:
                raise BoardError(f"did not take the TICK that starts realtime: {err}") from None
            return
        # Power-on: one tick a cycle before simulated time 0 puts the board in lockstep (it reads
        # its host link from then on, and announces what arrives) and sets its cycle's phase, so
        # that every boundary the core ticks is one of the firmware's.
        self.tick((hal.micros() - CYCLE_US) & U32)

    # ------------------------------------------------------------------ the core's firmware

    def tick(self, now_us: int) -> None:
        hal, link = self.hal, self.link
        with _as_board_errors(f" (after the TICK at board time {now_us} us)"):
            self._send_samples(hal)
            for notice in self._delivered(hal):
                self._horizon = notice.rx_end
                if notice.msg_id == COMMAND_ID:
                    self._commands.append(notice)
            link.plant_send("TICK", timeout_s=self.reply_s, board_time_us=now_us, rx_horizon=self._horizon,
                            flags=plant_link.TICK_REPORT_COUNTERS)
            output = link.take("OUTPUT", self.reply_s)
            counters = link.take("COUNTERS", self.reply_s)
        if link.take_all("PLANT_HELLO"):
            raise BoardError(RESTARTED)
        self._check_nothing_lost()
        if output.board_time_us != now_us:
            raise BoardError(f"refused the TICK at board time {now_us} us (it answered {output.board_time_us} us)")
        self._apply(output, counters, now_us)

    def serve(self) -> Iterator[BoardTick]:
        """Realtime: send the samples that have arrived by the HAL's now; then the ticks the
        board reported since the last call, one by one, each yielded with this object's state
        (mode, pulses, counters, the command in effect) as of that tick, so that a read holding
        several ticks gives each its own (its pulses drive the plant through the HAL at once)."""
        link = self.link
        with _as_board_errors():
            self._send_samples(self.hal)
        messages, link.plant_in = link.plant_in, []
        self._check_nothing_lost()
        now_s = time.monotonic()
        if not messages:
            if self._heard_s is not None and now_s - self._heard_s > self.reply_s:
                raise BoardError(f"silent: nothing on the plant link for {self.reply_s:g} s (a realtime board "
                                 "reports every cycle)")
            return
        self._heard_s = now_s
        for message in messages:
            name = message.NAME
            if name == "OUTPUT":
                if self._pending is not None:   # the tick before was not a cycle: it is done
                    yield self._reported(self._pending, None)
                self._pending = message
                self._apply_output(message)
            elif name == "COUNTERS":
                if self._pending is None:
                    raise BoardError("sent COUNTERS without the OUTPUT of its cycle")
                yield self._reported(self._pending, message)
                self._pending = None
            elif name == "RX_FRAME":
                if message.msg_id == COMMAND_ID:
                    self._commands.append(message)
            elif name == "PLANT_HELLO":
                raise BoardError(RESTARTED)

    def _check_nothing_lost(self) -> None:
        """A board frame lost on the plant link (a real serial line's error) leaves a tick's
        counters or a host frame's notice unmatched: the run cannot be followed past it."""
        lost = self.link.plant_frames_lost()
        if lost:
            raise BoardError(f"lost {lost} frame(s) on the plant link (gaps in their sequence numbers): its ticks "
                             "can no longer be followed; check the plant line (USART2, "
                             f"{plant_link.PLANT_BAUD} baud)")

    def _reported(self, output: Any, counters: Any) -> BoardTick:
        """A realtime tick: the commands its OUTPUT shows read, and for a cycle its counters, the
        command in effect and its place on the board's grid."""
        b = output.board_time_us
        read = self._take_read(output.rx_consumed)
        if read:
            self._newest_read = (read[-1], b)
        if counters is None:
            return BoardTick(b, output.rx_consumed, False)
        applied_before = self.counters.cmds_applied
        self._apply_counters(counters)
        self._command_in_effect(applied_before, *self._newest_read)
        self._newest_read = (None, 0)
        if self._next_cycle_us is None:   # the first cycle: the grid's origin
            self._next_cycle_us = (b + CYCLE_US) & U32
            return BoardTick(b, output.rx_consumed, True)
        due_us = self._next_cycle_us
        self._next_cycle_us, skipped = next_cycle(due_us, b)
        self._cycles += 1 + skipped
        return BoardTick(b, output.rx_consumed, True, self._cycles, diff_u32(b, due_us) - skipped * CYCLE_US, skipped)

    def _take_read(self, rx_consumed: int) -> list[Any]:
        """The THRUSTER_CMD notices a firmware that has read `rx_consumed` host bytes has read."""
        read = [c for c in self._commands if _within(c.rx_end, rx_consumed)]
        self._commands = self._commands[len(read):]
        return read

    def _command_in_effect(self, applied_before: int, newest: Any, read_us: int) -> None:
        """If the tick applied a command, the newest read is in effect (they are handled in
        order); none is once the board is not armed."""
        if self.counters.cmds_applied != applied_before and newest is not None:
            self.last_command = CommandSeen(newest.host_cycle, newest.state_time_us, read_us,
                                            (read_us - newest.state_time_us) & U32)
        if self.mode != spec.Mode.ARMED:
            self.last_command = None

    def link_counters(self) -> LinkCounters:
        return self._link

    def extra_counters(self, final: bool = False) -> dict[str, dict[str, int]]:
        """The board's plant-link and support counters (COUNTERS); at the end (`final`) also the
        emulator's receiver of the plant link (mid-run its count depends on when the board's
        notices happened to arrive, which is the wall clock's)."""
        counters = {"board": dict(self._board)}
        if final:
            counters["plant_link"] = self.link.plant_counters()
        return counters

    # ------------------------------------------------------------------ inside a tick

    def _send_samples(self, hal: Any) -> None:
        send = self.link.plant_send
        while (s := hal.imu_read()) is not None:
            send("IMU", meas_time_us=s.meas_time_us, roll=s.roll_rad, pitch=s.pitch_rad, yaw=s.yaw_rad,
                 p=s.p_radps, q=s.q_radps, r=s.r_radps)
        while (f := hal.pose_read()) is not None:
            send("POSE", meas_time_us=f.meas_time_us, north=f.north_m, east=f.east_m, down=f.down_m, yaw=f.yaw_rad)
        while (o := hal.obstacle_read()) is not None:
            (a, b, c), (p, q, r) = o.semi_axes_m, o.exponents
            (x, y, z), (vx, vy, vz) = o.center_m, o.velocity_mps
            send("OBSTACLE_FIX", meas_time_us=o.meas_time_us, slot=o.slot, shape=int(o.shape), semi_a=a, semi_b=b,
                 semi_c=c, exp_p=p, exp_q=q, exp_r=r, x=x, y=y, z=z, vx=vx, vy=vy, vz=vz)

    @staticmethod
    def _delivered(hal: Any) -> Iterable[Any]:
        """The notices the core has delivered to the board by now (its host input queue)."""
        while (notice := hal.uart_rx.pop(hal.now_us)) is not None:
            yield notice

    def _apply(self, output: Any, counters: Any, now_us: int) -> None:
        applied_before = self.counters.cmds_applied
        self._apply_counters(counters)
        self._apply_output(output)
        read = self._take_read(output.rx_consumed)
        self._command_in_effect(applied_before, read[-1] if read else None, now_us)

    def _apply_counters(self, counters: Any) -> None:
        for name in FIRMWARE_COUNTERS:
            setattr(self.counters, name, getattr(counters, name))
        self._link = LinkCounters(**{name: getattr(counters, name) for name in LINK_COUNTERS})
        self._board = {name: getattr(counters, name) for name in BOARD_COUNTERS}

    def _apply_output(self, output: Any) -> None:
        """The board's mode and its pins: new pulses drive the plant (through the HAL) now."""
        self.mode = spec.Mode(output.mode)
        self.failsafe_reason = spec.FailsafeReason(output.failsafe_reason)
        self.handshake = HANDSHAKES[output.handshake]
        pulses = tuple(getattr(output, f"pwm_{j}") for j in range(1, spec.N_THRUSTERS + 1))
        if pulses != self.pwm_us:
            self.pwm_us = pulses
            self.hal.pwm_write(pulses)


@contextmanager
def _as_board_errors(after: str = "") -> Iterator[None]:
    """The plant link's failures as the board's: silent (a wait ran out) or gone (it closed)."""
    try:
        yield
    except TimeoutError as err:
        raise BoardError(f"silent: {err}{after}") from None
    except BoardGoneError as err:
        raise BoardError(f"gone: {err}") from None


def _within(rx_end: int, consumed: int) -> bool:
    """A byte count at or before `consumed`, both running counts modulo 2^32."""
    return ((consumed - rx_end) & U32) < (1 << 31)


class BoardNotices:
    """The lockstep driver's end for an external board: the RX_FRAME notices it announces are the
    host input (emulator/drivers.py LinkEnd's interface); nothing is ever sent the host this way."""

    def __init__(self, link: BoardLink) -> None:
        self.link = link
        self.name = f"plant link of the board on {link.host_path}"

    def poll(self, timeout_s: float) -> None:
        """Wait up to `timeout_s` for the board's reports (a board gone is its error)."""
        with _as_board_errors():
            self.link.poll(timeout_s)

    def receive(self, timeout_s: float) -> list[Any]:
        link = self.link
        notices = link.take_all("RX_FRAME")
        if not notices:
            self.poll(timeout_s)
            notices = link.take_all("RX_FRAME")
        if link.take_all("PLANT_HELLO"):
            raise BoardError(RESTARTED)
        return notices

    def receive_by(self, timeout_s: float, also: tuple[Any, ...] = ()) -> list[Any]:
        return self.receive(timeout_s)

    def send(self, units: list[Any]) -> None:
        if units:
            raise AssertionError("the emulator never writes an external board's host link")
