"""The host's side of the board lifecycle (docs/PROTOCOL.md section 5, the HOST-* rules), pure.

Bytes or CAN frames and the host time in, the frames to send out: no clock, no I/O, no thread,
so every rule is tested with scripted input and time (tests/host/test_session.py), as the
firmware is. `host/link_board.py` is the edge that feeds it from a link and a clock.

    session = HostSession(LinkKind.SERIAL, TimeMode.LOCKSTEP)
    units = session.start(now_us)                 # HELLO + HEARTBEAT
    session.feed(chunk, now_us, received_ns)      # decode, handle every message
    session.poll(now_us)                          # the timers: timeouts, retries, link loss
    pending = session.take_state()                # the newest STATE not yet handed out
    units = session.answer(command, now_us)       # slot frame + THRUSTER_CMD, in one write
    units = session.idle_output(now_us)           # what is due when there is nothing to answer

Host time: integer microseconds that only grow. In lockstep it is board time, unwrapped
(`now_us` passed in is ignored; `session.now_us` is the newest board time seen); in realtime it
is the caller's monotonic clock, board times converted with the time-sync offset (HOST-TS-1).

Lifecycle (ros2_control's: unconfigured -> inactive -> active, one error path):

    CONNECTING --compatible board HELLO--> CONNECTED --ARM ACCEPTED--> (active) commanding
        ^  \\--incompatible HELLO--> REFUSED (an error; nothing more is sent)         |
        +---- board reset or link loss (HOST-RST-1, HOST-CMD-2, HOST-HB-2, HOST-ARM-3) --+

Arming policy (HOST-ARM-1..4; docs/FIL.md "Arming policy"): with `auto_arm` the host arms as
soon as the ARM preconditions hold (handshake, a heartbeat sent, a STATE with STATE_VALID);
without it, only after `request_arm()` (what a ground station's arm command will call). After
a failsafe or a board reset it re-arms the same way, at most `rearm_limit` times in any
REARM_WINDOW_US of host time (a persistent fault stops the run, a rare one in a long run does not); past
that, or on a refusal that cannot clear (a board fault), the session ends with an error.
"""

from __future__ import annotations

import enum
from collections import Counter, deque
from dataclasses import asdict, dataclass, field
from importlib import metadata
from typing import Any

import numpy as np

from host.board import BoardError, BoardRefusedError, Command, TimeMode
from host.board_time import TimeSync, board_to_host_us
from host.obstacle_table import ObstacleTable
from protocol import spec
from protocol.clock import Unwrapper, diff_u32
from protocol.codec import codec_of, make
from protocol.framing import Received
from protocol.handshake import describe_peer, hello, incompatibility
from protocol.port import LinkKind, SerialPort, make_port
from protocol.sequence import SeqEvent
from protocol.spec import AckCode, ArmAction, FailsafeReason, Mode, Role, StateFlags
from vehicle.obstacles import ObstacleSnapshot

U32 = 0xFFFF_FFFF
CYCLE_US = spec.CYCLE_MS * 1000
_US = {name: value * 1000 for name, value in spec.LIMIT.items() if name.endswith("_MS")}
_ID = {m.name: m.id for m in spec.MESSAGES}
_STATE_X = ("x", "y", "z", "phi", "theta", "psi", "u", "v", "w", "p", "q", "r")
_THRUST_FIELD = next(f for f in spec.BY_NAME["THRUSTER_CMD"].fields if f.name == "thrust_1")
WIRE_THRUST_RANGE_N = _THRUST_FIELD.value_range
DEFAULT_REARM_LIMIT = 5
REARM_WINDOW_US = 60_000_000
"""The window of the re-arm limit: at most rearm_limit re-arms in any minute."""
SLEW_US = CYCLE_US // 10
"""Most a state's dating moves back per state when the time-sync offset improves (realtime)."""
PWM_OUTPUTS_KEPT = 64
"""PWM_OUTPUTs kept for the next reception (10 Hz: 6 s of them; a loop takes them every cycle)."""


def host_version() -> tuple[int, int, int]:
    """This host's software version, from the installed package (HELLO sw_major.minor.patch)."""
    try:
        text = metadata.version("auvhil")
    except metadata.PackageNotFoundError:  # run from a source tree that was never installed
        return (0, 0, 0)
    parts = [int("".join(ch for ch in p if ch.isdigit()) or 0) for p in text.split(".")[:3]]
    return tuple(min(p, 255) for p in parts + [0] * (3 - len(parts)))  # type: ignore[return-value]


class Phase(enum.Enum):
    CONNECTING = "connecting"
    CONNECTED = "connected"
    REFUSED = "refused"


class Arming(enum.Enum):
    DISARMED = "disarmed"    # the board is not armed for this host
    ARMING = "arming"        # ARM(ARM) sent, no answer yet
    ARMED = "armed"          # ARM accepted: commands are honoured while STATE says ARMED
    DISARMING = "disarming"  # ARM(DISARM) sent, no answer yet


@dataclass(frozen=True)
class PendingState:
    """One STATE, decoded and dated, waiting to be handed to the loop."""

    time_us: int
    board_time_us: int
    x: np.ndarray
    flags: StateFlags
    cmd_cycle: int
    session: int
    received_us: int
    received_ns: int
    superseded: int     # older states it overtook before being taken

    @property
    def age_us(self) -> int:
        return self.received_us - self.time_us

    @property
    def late(self) -> bool:
        """Older than STATE_LATE_MS when it arrived: never controlled from (HOST-CMD-2)."""
        return self.age_us > _US["STATE_LATE_MS"]


@dataclass(frozen=True)
class SessionEvent:
    """A lifecycle event: `kind` is one of connected, refused, restart, armed, arm_refused,
    disarmed, disarm_unanswered, failsafe, failsafe_reason, disarmed_by_board, board_nack, error."""

    time_us: int
    kind: str
    detail: str


@dataclass
class HostCounters:
    """What the host side counts of the lifecycle (the link's own counters: port.counters())."""

    sessions: int = 0                # handshakes completed
    restarts: int = 0                # handshakes restarted (reset, link loss)
    hellos_sent: int = 0
    late_hello_replies: int = 0      # board HELLOs answering an earlier HELLO of the same attempt
    foreign_hellos: int = 0          # HELLOs not from a board (an echo, another host): ignored
    states: int = 0                  # STATE messages taken
    states_superseded: int = 0       # overtaken by a newer one before the loop took them
    states_ignored: int = 0          # duplicate or reordered (LINK-SEQ-2), or before the handshake
    states_late: int = 0             # older than STATE_LATE_MS on arrival
    commands_sent: int = 0           # THRUSTER_CMD sent
    commands_owed: int = 0           # of which answered (zero thrust) a lockstep STATE the loop never saw
    commands_flown: int = 0          # of which carried the controller's forces (active)
    commands_zero: int = 0           # of which were zero thrust (not active)
    commands_not_finite: int = 0     # forces with NaN/inf: sent as zero thrust
    forces_beyond_wire: int = 0      # forces beyond the wire's +-327.67 N: sent at the wire's limit
    arms_sent: int = 0               # ARM(ARM) frames, resends included
    disarms_sent: int = 0
    arm_resends: int = 0
    arms_accepted: int = 0
    rearms: int = 0                  # arms after the first one (after a failsafe or a reset)
    nacks: Counter = field(default_factory=Counter)   # refusal code -> count
    failsafes_seen: int = 0
    board_nacks: int = 0             # ACKs with a refusal to something else than ARM
    unsupported_answered: int = 0    # host-only messages from the board side, answered UNSUPPORTED
    time_sync_replies: int = 0
    time_sync_unmatched: int = 0     # replies to no request of this session
    heartbeats_sent: int = 0
    board_heartbeats: int = 0
    pwm_outputs: int = 0             # PWM_OUTPUT messages taken (the operator's SERVO_OUTPUT_RAW)

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["nacks"] = {AckCode(k).name: v for k, v in sorted(self.nacks.items())}
        return out


@dataclass
class _Timer:
    period_us: int
    next_us: int

    def due(self, now_us: int) -> bool:
        return now_us >= self.next_us

    def consume(self, now_us: int) -> None:
        """A send delayed by the slot keeps the phase; one more than a period late restarts it."""
        self.next_us += self.period_us
        if self.next_us <= now_us:
            self.next_us = now_us + self.period_us


@dataclass
class _ArmRequest:
    action: ArmAction
    seqs: list[int] = field(default_factory=list)   # every frame of this request (resends take new numbers)
    sent_us: int = 0

    @property
    def resends(self) -> int:
        return max(0, len(self.seqs) - 1)


class HostSession:
    def __init__(self, kind: LinkKind, mode: TimeMode, *, auto_arm: bool = True,
                 rearm_limit: int = DEFAULT_REARM_LIMIT, sw_version: tuple[int, int, int] | None = None,
                 idle_flush_us: int | None = None) -> None:
        if rearm_limit < 0:
            raise ValueError(f"rearm_limit must be >= 0, got {rearm_limit}")
        self.kind = kind
        self.mode = mode
        if idle_flush_us is not None and kind is LinkKind.SERIAL:
            self.port = SerialPort(spec.HOST, idle_flush_us)
        else:
            self.port = make_port(kind, spec.HOST)
        self.rearm_limit = rearm_limit
        self._rearm_times: deque[int] = deque()   # host times of the re-arms within the window
        self.sw_version = sw_version or host_version()
        self.phase = Phase.CONNECTING
        self.arming = Arming.DISARMED
        self.counters = HostCounters()
        self.obstacles = ObstacleTable()
        self.time_sync = TimeSync()
        self.error: BoardError | None = None
        self.events: list[SessionEvent] = []
        self.peer = ""
        self.board_mode: Mode | None = None
        self.failsafe_reason: FailsafeReason | None = None        # as the last STATUS says
        self.last_failsafe_reason: FailsafeReason | None = None   # the newest failsafe seen, kept
        self.status: dict[str, int] = {}
        self.link_status: dict[str, int] = {}
        self.pwm_us: tuple[int, ...] = ()
        # every PWM_OUTPUT since the last take_pwm_outputs() (board_time_us, pwm_us): the operator's
        # SERVO_OUTPUT_RAW, one per message; a caller that never takes them keeps the newest few
        self.pwm_outputs: deque[tuple[int, tuple[int, ...]]] = deque(maxlen=PWM_OUTPUTS_KEPT)
        self.sent_by_message: Counter = Counter()
        self.now_us = 0
        self.want_armed = auto_arm
        self._lockstep = mode is TimeMode.LOCKSTEP
        self._deaf_since_us: int | None = None   # realtime, serial: when the last read ended
        self._board_clock = Unwrapper(0)
        self._provisional_offset: float | None = None
        self._time_sync_t1: deque[int] = deque(maxlen=4)
        self._hello = _Timer(_US["HELLO_RETRY_MS"], 0)
        self._hellos_this_attempt = 0
        self._heard_since_hello = False
        self._replies_owed = 0            # board HELLOs still expected in answer to this attempt's
        self._replies_owed_until = 0      # ... until this host time
        self._heartbeat = _Timer(_US["HEARTBEAT_PERIOD_MS"], 0)
        self._sync = _Timer(_US["TIME_SYNC_PERIOD_MS"], 0)
        self._heartbeat_since_connect = False
        self._last_state_rx_us = 0
        self._last_board_heartbeat_us = 0
        self._board_uptime_ms: int | None = None
        self._last_state_flags = StateFlags(0)
        self._last_state_valid_us: int | None = None
        self._pending: PendingState | None = None
        self._offset_in_use: float | None = None       # realtime: board - host, as states are dated
        self._held: tuple[Received, int, int] | None = None   # realtime: a STATE before the handshake
        self._arm: _ArmRequest | None = None
        self._arm_blocked_until_valid_after: int | None = None
        self._arm_blocked_until_heartbeat = False
        self._ever_armed = False
        self._acks: deque[tuple[int, int]] = deque(maxlen=4)   # (request id, seq) to answer UNSUPPORTED
        self._last_tx_us: int | None = None
        self._owed: list[int] = []      # lockstep: board times of STATEs decoded but never handed out
        self.last_host_cycle = 0
        self.disarm_acknowledged = False

    # ------------------------------------------------------------------ inputs

    def start(self, now_us: int) -> list[Any]:
        """The first write: HELLO and HEARTBEAT together (docs/FIL.md, the lockstep contract)."""
        self._set_now(now_us)
        self._begin_connecting(self.now_us)
        return self.idle_output(now_us)

    def feed(self, unit: Any, now_us: int, received_ns: int = 0) -> None:
        """Bytes (serial) or one CAN frame (id, data) read at host time `now_us`."""
        self._set_now(now_us)
        self._heard_since_hello = True
        for received in self.port.feed(unit, self.now_us & U32):
            if self.phase is Phase.REFUSED:
                return
            self._handle(received, received_ns)
        if self._lockstep and isinstance(self.port, SerialPort):
            # Lockstep time is the newest board time seen, which these bytes may have moved on (a
            # STATE): they arrived then, so an unfinished frame at their end is that recent. A
            # board writing frame by frame (the C board, QEMU's USART) often leaves the host half
            # a frame after a STATE; stamped with the time before that STATE, the idle-line rule
            # would cut it at the next read.
            self.port.mark_busy(self.now_us & U32)

    def listening(self, now_us: int) -> None:
        """The host starts a read at host time `now_us`. The time since its last read ended, spent
        computing, is not idle line (LINK-SER-3): bytes that came meanwhile waited unread. A board
        that writes a frame byte by byte (QEMU's USART, a USB-serial adapter's packets) otherwise
        has the frame it was half through cut whenever a cycle computes for IDLE_FLUSH_US; the
        time spent listening, in this read and the ones before, still counts."""
        self._skip_deaf_time(now_us)
        self._deaf_since_us = None

    def not_listening(self, now_us: int) -> None:
        """The host's read ended at host time `now_us`: until the next, it does not listen."""
        if not self._lockstep and isinstance(self.port, SerialPort):   # lockstep: feed marks it
            self._deaf_since_us = now_us

    def _skip_deaf_time(self, now_us: int) -> None:
        if self._deaf_since_us is not None:
            self._set_now(now_us)
            self.port.pause(self._deaf_since_us & U32, self.now_us & U32)
            self._deaf_since_us = self.now_us

    def poll(self, now_us: int) -> None:
        """The timers, at host time `now_us` (lockstep: only board time moves them)."""
        self._skip_deaf_time(now_us)
        self._set_now(now_us)
        for received in self.port.poll(self.now_us & U32):
            self._handle(received, 0)
        if self.phase is not Phase.CONNECTED:
            return
        now = self.now_us
        if now - self._last_state_rx_us >= _US["STATE_TIMEOUT_MS"]:
            self._restart(f"no STATE for {(now - self._last_state_rx_us) / 1000:.0f} ms (STATE_TIMEOUT_MS): link lost")
        elif now - self._last_board_heartbeat_us >= _US["HEARTBEAT_TIMEOUT_MS"]:
            self._restart(f"no board HEARTBEAT for {(now - self._last_board_heartbeat_us) / 1000:.0f} ms "
                          "(HEARTBEAT_TIMEOUT_MS): board lost")
        elif (self._arm is not None and self._arm.seqs and now - self._arm.sent_us >= _US["ACK_TIMEOUT_MS"]
              and self._arm.resends >= spec.LIMIT["ACK_RETRIES"]):
            action = self._arm.action.name
            if self._arm.action is ArmAction.DISARM:
                self._event("disarm_unanswered", f"ARM({action}) unanswered after {spec.LIMIT['ACK_RETRIES']} resends: giving up")
                self._arm = None
                self.arming = Arming.DISARMED
            else:
                self._restart(f"ARM({action}) unanswered after {spec.LIMIT['ACK_RETRIES']} resends "
                              "(HOST-ARM-3): link lost")

    def request_arm(self) -> None:
        """Arm as soon as the preconditions hold (HOST-ARM-1)."""
        self.want_armed = True

    def request_disarm(self) -> None:
        """Stop commanding now and disarm the board: ARM(DISARM) in the next slot, resent until
        acknowledged (`disarm_acknowledged`). Without a session there is nothing to disarm (the
        board fails safe by itself when the host's heartbeats stop)."""
        self.want_armed = False
        if self.phase is not Phase.CONNECTED:
            self.arming = Arming.DISARMED
            self.disarm_acknowledged = True
            return
        self.disarm_acknowledged = False
        self.arming = Arming.DISARMING
        self._arm = _ArmRequest(ArmAction.DISARM)

    def retry_hello(self) -> None:
        """Make the HELLO due now. Lockstep: a board that has sent nothing since the last HELLO
        holds its clock until the host speaks, so that retry runs on the caller's wall clock
        (`heard_since_hello` False); once the board talks, retries run on board time."""
        self._hello.next_us = self.now_us

    @property
    def heard_since_hello(self) -> bool:
        """Anything from the board since the last HELLO was sent."""
        return self._heard_since_hello

    # ------------------------------------------------------------------ outputs

    def take_state(self) -> PendingState | None:
        state, self._pending = self._pending, None
        return state

    @property
    def active(self) -> bool:
        """Commands carry the controller's forces: armed by this host, and the newest STATE says
        ARMED and not FAILSAFE."""
        flags = self._last_state_flags
        return (self.phase is Phase.CONNECTED and self.arming is Arming.ARMED
                and bool(flags & StateFlags.ARMED) and not flags & StateFlags.FAILSAFE)

    def obstacle_snapshot(self, at_us: int) -> ObstacleSnapshot:
        return self.obstacles.snapshot(at_us)

    def answer(self, command: Command, now_us: int) -> list[Any]:
        """This cycle's slot frame (if one is due) and the THRUSTER_CMD answering a state,
        in that order, for one write (HOST-SCHED-1, HOST-CMD-1). Zero thrust unless active."""
        self._set_now(now_us)
        if self.phase is Phase.REFUSED:   # HOST-HS-2: nothing more
            return []
        units = self._owed_units() + self._slot_units(self.now_us)
        active = self.active
        forces = self._wire_forces(command.thrust_n) if active else np.zeros(spec.N_THRUSTERS)
        units += self._command_units(command.state_time_us, command.host_cycle, forces)
        self.last_host_cycle = command.host_cycle
        self.counters.commands_flown += active
        self.counters.commands_zero += not active
        self._last_tx_us = self.now_us
        return units

    def idle_output(self, now_us: int) -> list[Any]:
        """What is due without a state to answer: the HELLO (with a HEARTBEAT) while connecting;
        connected in realtime, the slot frame when no command has gone for a cycle. In lockstep
        slot frames ride with the answers (each one a tick of the board's clock)."""
        self._set_now(now_us)
        if self.phase is Phase.REFUSED:   # HOST-HS-2: nothing more
            return []
        now = self.now_us
        units = self._owed_units()
        if self.phase is Phase.CONNECTING and self._hello.due(now):
            self._hello.consume(now)
            self._hellos_this_attempt += 1
            self._heard_since_hello = False
            self.counters.hellos_sent += 1
            units += self._encode(hello(Role.HOST, self.sw_version))
            units += self._encode(self._heartbeat_message())
            self._last_tx_us = now
        elif (self.phase is Phase.CONNECTED and not self._lockstep
                and (self._last_tx_us is None or now - self._last_tx_us >= CYCLE_US)):
            slot = self._slot_units(now)
            if slot:
                self._last_tx_us = now
            units += slot
        return units

    def _owed_units(self) -> list[Any]:
        """Lockstep contract: every STATE the host decoded gets exactly one THRUSTER_CMD; the
        ones the loop never saw (before the handshake, overtaken, dropped by a restart) are
        answered here with zero thrust and the last host_cycle (the board ignores or counts
        them stale)."""
        units: list[Any] = []
        for board_time_us in self._owed:
            units += self._command_units(board_time_us, self.last_host_cycle, np.zeros(spec.N_THRUSTERS))
            self.counters.commands_owed += 1
        self._owed.clear()
        return units

    def _command_units(self, state_time_us: int, host_cycle: int, forces: np.ndarray) -> list[Any]:
        self.counters.commands_sent += 1
        return self._encode(make("THRUSTER_CMD", state_time_us=state_time_us & U32, host_cycle=host_cycle & 0xFFFF,
                                 **{f"thrust_{k + 1}": float(f) for k, f in enumerate(forces)}))

    def next_timer_us(self) -> int | None:
        """The host time at which something falls due or times out (realtime waits that long)."""
        if self.phase is Phase.CONNECTING:
            return self._hello.next_us
        if self.phase is not Phase.CONNECTED:
            return None
        times = [self._last_state_rx_us + _US["STATE_TIMEOUT_MS"],
                 self._last_board_heartbeat_us + _US["HEARTBEAT_TIMEOUT_MS"], self._heartbeat.next_us]
        if not self._lockstep:
            times.append(self._sync.next_us)
        if self._arm is not None:
            times.append(self._arm.sent_us + _US["ACK_TIMEOUT_MS"])
        return min(times)

    def counters_snapshot(self) -> dict[str, Any]:
        return {**self.counters.as_dict(), "link": asdict(self.port.counters()),
                "frames_sent": dict(sorted(self.sent_by_message.items())),
                "obstacles": asdict(self.obstacles.counters), "time_sync_rejected": self.time_sync.rejected}

    # ------------------------------------------------------------------ handling

    def _handle(self, received: Received, received_ns: int) -> None:
        message = received.message
        name = codec_of(message).spec.name
        if name == "HELLO":
            self._on_hello(received)
            return
        if name == "STATE" and received.seq_event in (SeqEvent.DUPLICATE, SeqEvent.REORDERED):
            self.counters.states_ignored += 1   # LINK-SEQ-2: an old state never overwrites a newer one
            return
        if self.phase is not Phase.CONNECTED:
            if name != "STATE":
                return
            # HOST-HS-1: a STATE is not used before the board's HELLO.
            if self._lockstep:
                # Answered at once (zero thrust): the board's clock waits for that answer, and
                # the HELLO that would end the wait may be behind it. Board time runs on, so a
                # HELLO whose answer was lost on the line is repeated on board time.
                self.counters.states_ignored += 1
                self._owe(message.board_time_us)
                self.now_us = max(self.now_us, self._board_clock.newest(message.board_time_us))
            else:   # realtime: kept; if the board's HELLO follows, it is the session's first state
                self._drop_held()
                self._held = (received, self.now_us, received_ns)
            return
        if name == "STATE":
            self._on_state(received, received_ns)
            return
        handler = {
            "HEARTBEAT": self._on_heartbeat, "ACK": self._on_ack, "TIME_SYNC_RESP": self._on_time_sync,
            "OBSTACLE": self._on_obstacle, "STATUS": self._on_status, "LINK_STATUS": self._on_link_status,
            "PWM_OUTPUT": self._on_pwm_output,
        }.get(name)
        if handler is None:  # THRUSTER_CMD, ARM, TIME_SYNC_REQ from the board side (HOST-LINK-1)
            self._acks.append((message.ID, received.seq))
            self.counters.unsupported_answered += 1
            return
        handler(received)

    def _drop_held(self) -> None:
        if self._held is not None:
            self.counters.states_ignored += 1
            self._held = None

    def _owe(self, board_time_us: int) -> None:
        if self._lockstep:
            self._owed.append(board_time_us)

    def _on_hello(self, received: Received) -> None:
        message = received.message
        if message.role != Role.BOARD:
            self.counters.foreign_hellos += 1
            return
        problem = incompatibility(message, received.version, Role.HOST)
        peer = describe_peer(message, received.version)
        if problem is not None:  # HOST-HS-2: report both sides, send nothing more
            ours = (f"host software {'.'.join(map(str, self.sw_version))}, wire version {spec.WIRE_VERSION}, "
                    f"schema 0x{spec.SCHEMA_HASH:08X}")
            self.phase = Phase.REFUSED
            self.error = BoardRefusedError(f"board refused: {problem} (board: {peer}; host: {ours})")
            self._event("refused", str(self.error))
            return
        if self.phase is Phase.CONNECTED:
            # The answer to one of this attempt's HELLOs (BOARD-HS-2) comes from a handshaken board,
            # right after the STATE of its cycle (a board not handshaken sends no STATE, BOARD-HS-1);
            # an announce from a board that reset or dropped the handshake comes without one.
            if (self._replies_owed > 0 and self.now_us <= self._replies_owed_until
                    and self.now_us - self._last_state_rx_us < CYCLE_US // 2):
                self._replies_owed -= 1
                self.counters.late_hello_replies += 1
                return
            self._restart("board HELLO while connected: the board reset or dropped the handshake (HOST-RST-1)")
            return
        # Realtime: the HELLO accepted may be the board's announce (BOARD-HS-1) sent before ours
        # arrived, so every HELLO of this attempt may still be answered: those answers are not a
        # reset. A board answers in its next slot; after HELLO_RETRY_MS a HELLO is a reset again.
        # Lockstep: the board's clock is held until the host's first bytes, and a retry goes only
        # when the board has said nothing or its answer did not come in HELLO_RETRY_MS of board
        # time (lost on the line), so the HELLO accepted is the one answer: any other is a reset.
        self._replies_owed = 0 if self._lockstep else self._hellos_this_attempt
        self._replies_owed_until = self.now_us + _US["HELLO_RETRY_MS"]
        self._connect(peer)

    def _connect(self, peer: str) -> None:
        """HOST-HS-4: a new session; forget the board's streams, time sync and obstacles."""
        now = self.now_us
        self.phase = Phase.CONNECTED
        self.peer = peer
        self.counters.sessions += 1
        self.port.reset_rx_sequence()
        self.time_sync.forget()
        self._provisional_offset = None
        self._offset_in_use = None
        self._time_sync_t1.clear()
        self.obstacles.clear()
        self._last_state_rx_us = now
        self._last_board_heartbeat_us = now
        self._board_uptime_ms = None
        self._heartbeat = _Timer(_US["HEARTBEAT_PERIOD_MS"], now)   # HOST-HB-1: the first at once
        self._sync = _Timer(_US["TIME_SYNC_PERIOD_MS"], now + CYCLE_US)   # after the first heartbeat
        self._heartbeat_since_connect = False
        self._last_state_flags = StateFlags(0)
        self._last_state_valid_us = None
        self._arm_blocked_until_heartbeat = False
        self._arm_blocked_until_valid_after = None
        self._event("connected", f"connected (session {self.counters.sessions}): {peer}")
        held, self._held = self._held, None
        if held is not None:   # the STATE the board sent with its HELLO reply, in the same cycle
            received, rx_us, rx_ns = held
            self._on_state(received, rx_ns, rx_us)

    def _on_state(self, received: Received, received_ns: int, received_us: int | None = None) -> None:
        m = received.message
        if self._lockstep:   # the host's clock is board time: this STATE is now
            time_us = self._board_clock.newest(m.board_time_us)
            self.now_us = rx_us = max(self.now_us, time_us)
        else:
            rx_us = self.now_us if received_us is None else received_us
            if self.time_sync.best is None and self._provisional_offset is None:
                # Until the first TIME_SYNC reply: the offset that makes this STATE's age zero.
                self._provisional_offset = float(diff_u32(m.board_time_us, rx_us & U32))
            self._slew_offset()
            time_us = board_to_host_us(m.board_time_us, self._offset(), rx_us)
        flags = StateFlags(m.flags)
        self.counters.states += 1
        superseded = 0
        if self._pending is not None:
            superseded = self._pending.superseded + 1
            self.counters.states_superseded += 1
            self._owe(self._pending.board_time_us)
        self._pending = PendingState(time_us, m.board_time_us, np.array([getattr(m, k) for k in _STATE_X], dtype=float),
                                     flags, m.cmd_cycle, self.counters.sessions, rx_us, received_ns, superseded)
        if rx_us - time_us > _US["STATE_LATE_MS"]:
            self.counters.states_late += 1
        self._last_state_rx_us = rx_us
        self._last_state_flags = flags
        if flags & StateFlags.STATE_VALID:
            self._last_state_valid_us = rx_us
        if self.arming is Arming.ARMED and (flags & StateFlags.FAILSAFE or not flags & StateFlags.ARMED):
            self._lost_arming("FAILSAFE" if flags & StateFlags.FAILSAFE else "DISARMED")

    def _lost_arming(self, board_mode: str) -> None:
        """HOST-ARM-4: the board stopped honouring commands; re-arm by the policy."""
        self.arming = Arming.DISARMED
        self.counters.failsafes_seen += board_mode == "FAILSAFE"
        left = self.rearm_limit - len(self._recent_rearms())
        self._event("failsafe" if board_mode == "FAILSAFE" else "disarmed_by_board",
                    f"board {board_mode} while armed: commanding stopped"
                    + (f" (re-arming: {left} re-arms left in this minute)" if self.want_armed else ""))

    def _recent_rearms(self) -> deque[int]:
        """The re-arms within the last REARM_WINDOW_US."""
        while self._rearm_times and self.now_us - self._rearm_times[0] >= REARM_WINDOW_US:
            self._rearm_times.popleft()
        return self._rearm_times

    def _on_heartbeat(self, received: Received) -> None:
        m = received.message
        self.counters.board_heartbeats += 1
        self._last_board_heartbeat_us = self.now_us
        self.board_mode = _mode(m.mode)
        if self._board_uptime_ms is not None and diff_u32(m.uptime_ms, self._board_uptime_ms) < 0:
            self._restart(f"board uptime went back from {self._board_uptime_ms} to {m.uptime_ms} ms: "
                          "the board reset (HOST-RST-1)")
            return
        self._board_uptime_ms = m.uptime_ms

    def _on_ack(self, received: Received) -> None:
        m = received.message
        arm = self._arm
        if m.request_id != _ID["ARM"] or arm is None or m.request_seq not in arm.seqs:
            if m.code != AckCode.ACCEPTED:   # e.g. UNSUPPORTED to a message this host sent
                self.counters.board_nacks += 1
                request = spec.BY_ID[m.request_id].name if m.request_id in spec.BY_ID else f"id {m.request_id}"
                self._event("board_nack", f"board answered {request} #{m.request_seq} with {_code_name(m.code)}")
            return
        self._arm = None
        code = _code(m.code)
        if arm.action is ArmAction.DISARM:
            self.arming = Arming.DISARMED
            self.disarm_acknowledged = True
            self._event("disarmed", "disarmed" if code is AckCode.ACCEPTED else f"DISARM refused: {_code_name(m.code)}")
            return
        if code is AckCode.ACCEPTED:
            self.arming = Arming.ARMED
            self.counters.arms_accepted += 1
            if self._ever_armed:
                self.counters.rearms += 1
                self._rearm_times.append(self.now_us)
            self._ever_armed = True
            self._event("armed", "armed")
            return
        self.arming = Arming.DISARMED
        self.counters.nacks[m.code] += 1
        self._event("arm_refused", f"ARM refused: {_code_name(m.code)}")
        if code is AckCode.STATE_INVALID:
            self._arm_blocked_until_valid_after = self.now_us + _US["ACK_TIMEOUT_MS"]
        elif code is AckCode.NO_HEARTBEAT:
            self._arm_blocked_until_heartbeat = True
        elif code in (AckCode.NOT_HANDSHAKEN, AckCode.INCOMPATIBLE):
            self._restart(f"ARM refused {code.name}: the board has no session with this host")
        else:  # FAILSAFE_ACTIVE (a board fault), BAD_VALUE, UNSUPPORTED, unknown: it will not clear
            self._fail(BoardRefusedError(f"board refuses to arm: {_code_name(m.code)}"
                                         + (" (a board fault; see its STATUS)" if code is AckCode.FAILSAFE_ACTIVE else "")))

    def _on_time_sync(self, received: Received) -> None:
        if self._lockstep:
            return
        m = received.message
        if m.t1_host_us not in self._time_sync_t1:
            self.counters.time_sync_unmatched += 1
            return
        self._time_sync_t1.remove(m.t1_host_us)
        if self.time_sync.add(m.t1_host_us, m.t2_board_rx_us, m.t3_board_tx_us, self.now_us) is not None:
            self.counters.time_sync_replies += 1

    def _on_obstacle(self, received: Received) -> None:
        m = received.message
        meas_us = self._board_to_host(m.meas_time_us)
        self.obstacles.update(m, meas_us, self.now_us)

    def _on_status(self, received: Received) -> None:
        m = received.message
        self.status = {f.name: getattr(m, f.name) for f in spec.BY_NAME["STATUS"].fields}
        self.board_mode = _mode(m.mode)
        try:
            self.failsafe_reason = FailsafeReason(m.failsafe_reason)
        except ValueError:
            self.failsafe_reason = None
        if self.board_mode is Mode.FAILSAFE and self.failsafe_reason not in (None, FailsafeReason.NONE):
            if self.last_failsafe_reason is not self.failsafe_reason:
                self._event("failsafe_reason", f"board failsafe reason: {self.failsafe_reason.name}")
            self.last_failsafe_reason = self.failsafe_reason
            if self.failsafe_reason is FailsafeReason.BOARD_FAULT:
                self._fail(BoardRefusedError("board in FAILSAFE(BOARD_FAULT): its config store failed its "
                                             "checks; it will not arm until restarted with a valid config"))
        if self.arming is Arming.ARMED and self.board_mode is not Mode.ARMED:
            self._lost_arming(self.board_mode.name if self.board_mode else f"mode {m.mode}")

    def _on_link_status(self, received: Received) -> None:
        m = received.message
        self.link_status = {f.name: getattr(m, f.name) for f in spec.BY_NAME["LINK_STATUS"].fields}

    def _on_pwm_output(self, received: Received) -> None:
        m = received.message
        self.pwm_us = tuple(getattr(m, f"pwm_{k + 1}") for k in range(spec.N_THRUSTERS))
        self.pwm_outputs.append((m.board_time_us, self.pwm_us))
        self.counters.pwm_outputs += 1
        if self._lockstep:
            self.now_us = max(self.now_us, self._board_clock.newest(m.board_time_us))

    # ------------------------------------------------------------------ lifecycle

    def _begin_connecting(self, now: int) -> None:
        self.phase = Phase.CONNECTING
        self._hello = _Timer(_US["HELLO_RETRY_MS"], now)
        self._hellos_this_attempt = 0
        self._replies_owed = 0

    def _restart(self, why: str) -> None:
        """HOST-RST-1: stop commanding, forget the board, handshake again at once."""
        self._event("restart", why)
        self.counters.restarts += 1
        self.arming = Arming.DISARMED
        self._arm = None
        if self._pending is not None:
            self._owe(self._pending.board_time_us)
            self._pending = None
        self._drop_held()
        self._acks.clear()
        self.port.reset_rx_sequence()
        self.time_sync.forget()
        self.obstacles.clear()
        self.board_mode = None
        if self._lockstep:  # the board may have restarted its clock: host time goes on one cycle later
            self._board_clock = Unwrapper(self.now_us + CYCLE_US)
        self._begin_connecting(self.now_us)

    def _fail(self, error: BoardError) -> None:
        if self.error is None:
            self.error = error
            self._event("error", str(error))
        self.want_armed = False

    # ------------------------------------------------------------------ the slot

    def _slot_units(self, now: int) -> list[Any]:
        """HOST-SCHED-1: the first due of ACK > ARM > HELLO > TIME_SYNC_REQ > HEARTBEAT."""
        if self._acks:
            request_id, seq = self._acks.popleft()
            return self._encode(make("ACK", request_id=request_id, request_seq=seq, code=AckCode.UNSUPPORTED))
        arm = self._arm_due(now)
        if arm is not None:
            units = self._encode(make("ARM", action=arm.action))
            self.counters.arm_resends += bool(arm.seqs)
            arm.seqs.append(_seq_of(units, self.kind))
            arm.sent_us = now
            if arm.action is ArmAction.ARM:
                self.counters.arms_sent += 1
            else:
                self.counters.disarms_sent += 1
            return units
        if self.phase is not Phase.CONNECTED:
            return []
        if not self._lockstep and self._sync.due(now):
            self._sync.consume(now)
            self._time_sync_t1.append(now & U32)
            return self._encode(make("TIME_SYNC_REQ", t1_host_us=now & U32))
        if self._heartbeat.due(now):
            self._heartbeat.consume(now)
            self._heartbeat_since_connect = True
            self._arm_blocked_until_heartbeat = False
            return self._encode(self._heartbeat_message())
        return []

    def _arm_due(self, now: int) -> _ArmRequest | None:
        arm = self._arm
        if arm is not None:  # unanswered: resend after ACK_TIMEOUT_MS, up to ACK_RETRIES (HOST-ARM-2)
            if not arm.seqs or (now - arm.sent_us >= _US["ACK_TIMEOUT_MS"] and arm.resends < spec.LIMIT["ACK_RETRIES"]):
                return arm
            return None
        if self._may_arm(now):
            self.arming = Arming.ARMING
            self._arm = _ArmRequest(ArmAction.ARM)
            return self._arm
        return None

    def _may_arm(self, now: int) -> bool:
        """HOST-ARM-1 and the re-arm policy."""
        if not (self.want_armed and self.error is None and self.phase is Phase.CONNECTED
                and self.arming is Arming.DISARMED and self._heartbeat_since_connect
                and not self._arm_blocked_until_heartbeat and self._last_state_flags & StateFlags.STATE_VALID):
            return False
        blocked = self._arm_blocked_until_valid_after
        if blocked is not None:
            if self._last_state_valid_us is None or self._last_state_valid_us < blocked:
                return False
            self._arm_blocked_until_valid_after = None
        if self._ever_armed and len(self._recent_rearms()) >= self.rearm_limit:
            reason = self.last_failsafe_reason.name if self.last_failsafe_reason else "unknown"
            self._fail(BoardRefusedError(
                f"board stopped honouring commands {len(self._rearm_times) + 1} times within a minute "
                f"(last failsafe reason: {reason}); re-arm limit {self.rearm_limit} reached"))
            return False
        return True

    # ------------------------------------------------------------------ helpers

    def _set_now(self, now_us: int) -> None:
        if not self._lockstep:
            self.now_us = max(self.now_us, now_us)

    def _slew_offset(self) -> None:
        """Take the best offset for dating states, without ever dating a state before the one
        before it: a change that moves host times forward is taken at once, one that moves them
        back (the first TIME_SYNC reply correcting the provisional offset of a STATE that had
        waited in a buffer) by at most SLEW_US per state, so consecutive states stay at least
        CYCLE_US - SLEW_US apart (NTP's slew, for the same reason)."""
        best = self.time_sync.best
        target = best.offset_us if best is not None else (self._provisional_offset or 0.0)
        current = self._offset_in_use
        if current is None or target <= current:
            self._offset_in_use = target
        else:
            self._offset_in_use = min(target, current + SLEW_US)

    def _offset(self) -> float:
        """Board minus host clock, as states and obstacles are dated now (realtime)."""
        if self._offset_in_use is not None:
            return self._offset_in_use
        best = self.time_sync.best
        return best.offset_us if best is not None else (self._provisional_offset or 0.0)

    def _board_to_host(self, board_u32: int) -> int:
        if self._lockstep:
            return self._board_clock.relative(board_u32) if self._board_clock.started else self.now_us
        return board_to_host_us(board_u32, self._offset(), self.now_us)

    def _heartbeat_message(self):
        self.counters.heartbeats_sent += 1
        mode = Mode.ARMED if self.active else Mode.DISARMED
        return make("HEARTBEAT", uptime_ms=(self.now_us // 1000) & U32, mode=mode)

    def _encode(self, message) -> list[Any]:
        self.sent_by_message[codec_of(message).spec.name] += 1
        return self.port.encode(message)

    def _wire_forces(self, thrust_n) -> np.ndarray:
        forces = np.asarray(thrust_n, dtype=float).reshape(-1)
        if forces.shape != (spec.N_THRUSTERS,):
            raise ValueError(f"a command has {spec.N_THRUSTERS} forces, got shape {np.shape(thrust_n)}")
        if not np.all(np.isfinite(forces)):
            self.counters.commands_not_finite += 1
            return np.zeros(spec.N_THRUSTERS)
        lo, hi = WIRE_THRUST_RANGE_N
        beyond = (forces < lo) | (forces > hi)
        if beyond.any():
            self.counters.forces_beyond_wire += int(beyond.sum())
            forces = np.clip(forces, lo, hi)
        return forces

    def _event(self, kind: str, text: str) -> None:
        self.events.append(SessionEvent(self.now_us, kind, text))


def _seq_of(units: list[Any], kind: LinkKind) -> int:
    """The sequence number a message was sent with: byte 4 of a serial frame (after the start
    marker, version and id), data byte 0 of a CAN message's first fragment (PROTOCOL.md 2, 7)."""
    return units[0][4] if kind is LinkKind.SERIAL else units[0][1][0]


def _code(value: int) -> AckCode | None:
    try:
        return AckCode(value)
    except ValueError:
        return None


def _code_name(value: int) -> str:
    code = _code(value)
    return code.name if code is not None else f"code {value}"


def _mode(value: int) -> Mode | None:
    try:
        return Mode(value)
    except ValueError:
        return None
