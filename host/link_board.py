"""A `Board` over a link: the interface board (real, or the emulator) on a serial line, a pty,
a CAN bus, or an in-memory pair in the same process (docs/FIL.md, "The link board").

    board = LinkBoard.open("serial:/dev/ttyUSB0@115200", TimeMode.REALTIME)
    board = LinkBoard(host_end, TimeMode.LOCKSTEP)      # any transport.ByteLink or FrameLink

The lifecycle rules live in the pure `host.session.HostSession`; this class is its edge: it
reads the link, stamps what arrives with the host clock, writes what the session wants sent,
and waits. The host clock is `time.monotonic_ns` in realtime and board time in lockstep (the
session's); wall-clock time is used only to declare a silent board dead (`grace_s`, and
`connect_s` for the first handshake) and, in lockstep, to repeat a HELLO the board's held clock
would never time out.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

from host.board import (BoardError, BoardLostError, BoardSilentError, BoardState, BoardStatus, Command,
                        Reception, ReceptionKind, TimeMode)
from host.session import DEFAULT_REARM_LIMIT, Arming, HostSession, PendingState, Phase
from protocol import spec
from protocol.port import LinkKind
from transport import ByteLink, FrameLink, open_link
from transport.errors import LinkError, LinkPeerGoneError, LinkTimeoutError

log = logging.getLogger("auvhil.host")

DEFAULT_GRACE_S = 1.0
"""A board (or emulator) silent this long (wall clock) is dead: the lockstep contract's grace."""
DEFAULT_CONNECT_S = 10.0
"""How long the first handshake may take (the board may still be booting, or the emulator
starting up)."""
_ACK_TIMEOUT_US = spec.LIMIT["ACK_TIMEOUT_MS"] * 1000
_HELLO_RETRY_S = spec.LIMIT["HELLO_RETRY_MS"] / 1000
_WARNINGS = frozenset({"refused", "restart", "arm_refused", "failsafe", "disarmed_by_board", "board_nack", "error",
                       "disarm_unanswered"})
_DRAIN_READS = 64   # reads without waiting after one that returned data: what has already arrived


class LinkBoard:
    def __init__(self, link: ByteLink | FrameLink, mode: TimeMode = TimeMode.REALTIME, *,
                 grace_s: float = DEFAULT_GRACE_S, connect_s: float = DEFAULT_CONNECT_S, auto_arm: bool = True,
                 rearm_limit: int = DEFAULT_REARM_LIMIT, sw_version: tuple[int, int, int] | None = None,
                 idle_flush_us: int | None = None, clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        """`clock_ns` is the host's monotonic clock (realtime host time, and the wall clock of
        the grace periods): a test passes a simulated one. `idle_flush_us` overrides the serial
        idle-line time (HOST-LINK-2: above a USB-serial adapter's latency timer)."""
        if not isinstance(link, (ByteLink, FrameLink)):
            raise TypeError(f"a LinkBoard needs a transport ByteLink or FrameLink, got {type(link).__name__}")
        for name, value in (("grace_s", grace_s), ("connect_s", connect_s)):
            if not (isinstance(value, (int, float)) and 0 < value < float("inf")):
                raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")
        self.link = link
        self.mode = TimeMode(mode)
        self.grace_s = float(grace_s)
        self.connect_s = max(float(connect_s), self.grace_s)
        kind = LinkKind.SERIAL if isinstance(link, ByteLink) else LinkKind.CAN
        self.session = HostSession(kind, self.mode, auto_arm=auto_arm, rearm_limit=rearm_limit,
                                   sw_version=sw_version, idle_flush_us=idle_flush_us)
        self._clock_ns = clock_ns
        self._lockstep = self.mode is TimeMode.LOCKSTEP
        self._origin_ns = clock_ns()
        self._started = False
        self._closed = False
        self._last_rx_wall = 0.0
        self._last_hello_wall = 0.0
        self._disconnected_since_wall = 0.0
        self._restarts_seen = 0
        self._ever_connected = False
        self._unanswered: BoardState | None = None
        self.disarmed_cleanly: bool | None = None   # after close(): was the DISARM acknowledged
        self.closing_events: tuple[tuple[str, str], ...] = ()   # the lifecycle events of close()

    @classmethod
    def open(cls, spec_text: str, mode: TimeMode = TimeMode.REALTIME, **options) -> LinkBoard:
        """Open a host link spec (`serial:PATH[@BAUD]`, `can:INTERFACE:CHANNEL[@BITRATE]`;
        docs/TRANSPORTS.md) and wrap it. Errors: transport's LinkSpecError, LinkUnavailableError,
        LinkOpenError."""
        return cls(open_link(spec_text, role="host"), mode, **options)

    # ------------------------------------------------------------------ Board

    def receive(self, timeout_us: int) -> Reception:
        """The newest state, waiting at most `timeout_us` of host time (lockstep: board time,
        which moves only when the board sends; a board silent for `grace_s` raises)."""
        self._start()
        if self._unanswered is not None:
            # Lockstep contract: every STATE handed out gets its answer, even one the loop skipped.
            self.command(Command.zero(self._unanswered, self.session.last_host_cycle))
        deadline = self._now() + max(0, int(timeout_us))
        while True:
            self._raise_if_failed()
            pending = self.session.take_state()
            if pending is not None:
                return self._reception(pending)
            now = self._now()
            if now >= deadline:
                return Reception(ReceptionKind.NONE, now, events=self._take_events(),
                                 pwm_outputs=self._take_pwm_outputs())
            self._read(self._wait_s(deadline))
            self._tick()

    def command(self, command: Command) -> None:
        self._write(self.session.answer(command, self._now()))
        self._unanswered = None

    def arm(self) -> None:
        self.session.request_arm()

    def disarm(self) -> None:
        self.session.request_disarm()

    def status(self) -> BoardStatus:
        s = self.session
        return BoardStatus(connected=s.phase is Phase.CONNECTED, mode=s.board_mode, failsafe_reason=s.failsafe_reason,
                           peer=s.peer, status=dict(s.status), link_status=dict(s.link_status), pwm_us=s.pwm_us,
                           counters={**s.counters_snapshot(), "transport": self.link.counters.as_dict(),
                                     "phase": s.phase.value, "arming": s.arming.value})

    def close(self) -> None:
        """Disarm and wait for the ACK (at most ACK_RETRIES resends, and the grace for a silent
        board), answering every STATE meanwhile with zero thrust; then close the link. A board
        that refused the handshake is sent nothing more (HOST-HS-2)."""
        if self._closed:
            return
        self._closed = True
        try:
            if (self._started and self.session.phase is Phase.CONNECTED and not self.link.closed
                    and not self.link.peer_gone):
                self.disarmed_cleanly = self._disarm_and_wait()
        except (BoardError, LinkError) as err:
            log.warning("%s", err)
            self.disarmed_cleanly = False
        finally:
            self.closing_events = self._take_events()
            self.link.close()

    # ------------------------------------------------------------------ internals

    def _start(self) -> None:
        if self._closed:
            raise BoardLostError(f"board: the link board on {self.link.name} is closed")
        if self._started:
            return
        self._started = True
        now_wall = self._wall_s()
        self._last_rx_wall = self._last_hello_wall = self._disconnected_since_wall = now_wall
        self._write(self.session.start(self._now()))

    def _now(self) -> int:
        if self._lockstep:
            return self.session.now_us
        return (self._clock_ns() - self._origin_ns) // 1000

    def _wall_s(self) -> float:
        return self._clock_ns() * 1e-9

    def _wait_s(self, deadline_us: int) -> float:
        """How long the next read may wait: until the deadline or the session's next timer
        (realtime), bounded by the grace; in lockstep by the grace and the HELLO retry."""
        now_wall = self._wall_s()
        limit = (self.grace_s if self._ever_connected else self.connect_s) - (now_wall - self._last_rx_wall)
        if self._lockstep:
            if self.session.phase is Phase.CONNECTING:
                limit = min(limit, _HELLO_RETRY_S - (now_wall - self._last_hello_wall))
            return max(0.0, limit)
        now = self._now()
        wake = deadline_us
        timer = self.session.next_timer_us()
        if timer is not None:
            wake = min(wake, timer)
        return max(0.0, min(limit, (wake - now) / 1e6))

    def _read(self, wait_s: float) -> None:
        """One read that may wait, then whatever has already arrived, each piece stamped."""
        self.session.listening(self._now())
        try:
            got = self._read_one(wait_s)
            reads = 0
            while got and reads < _DRAIN_READS:
                got = self._read_one(0.0)
                reads += 1
        except LinkPeerGoneError as err:
            raise BoardLostError(f"board: the link closed at the other end ({err})") from err
        except LinkError as err:
            raise BoardLostError(f"board: link failed ({err})") from err
        finally:
            self.session.not_listening(self._now())

    def _read_one(self, wait_s: float) -> bool:
        if isinstance(self.link, ByteLink):
            unit = self.link.read(wait_s)
            if not unit:
                return False
        else:
            frame = self.link.recv(wait_s)
            if frame is None:
                return False
            unit = (frame.arbitration_id if frame.is_standard_data else -1, frame.data)
        self._last_rx_wall = self._wall_s()
        self.session.feed(unit, self._now(), time.perf_counter_ns())
        return True

    def _tick(self) -> None:
        """After input or a wait: the session's timers, then what is due without a state."""
        s = self.session
        s.poll(self._now())
        now_wall = self._wall_s()
        if s.phase is Phase.CONNECTED:
            self._ever_connected = True
        if s.counters.restarts != self._restarts_seen:   # the handshake restarted: a new attempt
            self._restarts_seen = s.counters.restarts
            self._disconnected_since_wall = now_wall
        if (self._lockstep and s.phase is Phase.CONNECTING and not s.heard_since_hello
                and now_wall - self._last_hello_wall >= _HELLO_RETRY_S):
            s.retry_hello()   # the board's clock is held: nothing can come until the host speaks
        units = s.idle_output(self._now())
        if units and s.phase is Phase.CONNECTING:
            self._last_hello_wall = now_wall
        self._write(units)

    def _raise_if_failed(self) -> None:
        s = self.session
        if s.error is not None:
            self._take_events()
            raise s.error
        now_wall = self._wall_s()
        grace = self.grace_s if self._ever_connected else self.connect_s
        if now_wall - self._last_rx_wall > grace:
            side = "emulator (lockstep)" if self._lockstep else "board"
            raise BoardSilentError(f"board: {side} silent for {now_wall - self._last_rx_wall:.1f} s on {self.link.name} "
                                   f"(grace {grace:g} s)")
        if s.phase is Phase.CONNECTING and now_wall - self._disconnected_since_wall > grace:
            what = "first handshake" if not self._ever_connected else "handshake after the link was lost"
            raise BoardLostError(f"board: no {what} within {grace:g} s on {self.link.name} "
                                 f"({s.counters.hellos_sent} HELLOs sent)")

    def _reception(self, pending: PendingState) -> Reception:
        s = self.session
        state = BoardState(pending.time_us, pending.board_time_us, pending.x, s.obstacle_snapshot(pending.time_us),
                           pending.flags, pending.cmd_cycle, pending.session)
        late = pending.late
        if self._lockstep and not late:
            self._unanswered = state
        return Reception(ReceptionKind.LATE if late else ReceptionKind.STATE, self._now(), state, active=s.active,
                         age_us=pending.age_us, received_ns=pending.received_ns, superseded=pending.superseded,
                         events=self._take_events(), pwm_outputs=self._take_pwm_outputs())

    def _write(self, units: list) -> None:
        if not units:
            return
        try:
            if isinstance(self.link, ByteLink):
                self.link.write(b"".join(units))
            else:
                for arbitration_id, data in units:
                    self.link.send(arbitration_id, data)
        except LinkPeerGoneError as err:
            raise BoardLostError(f"board: the link closed at the other end ({err})") from err
        except LinkTimeoutError as err:
            raise BoardLostError(f"board: stopped reading ({err})") from err
        except LinkError as err:
            raise BoardLostError(f"board: link failed ({err})") from err

    def _take_events(self) -> tuple[tuple[str, str], ...]:
        events = tuple((e.kind, e.detail) for e in self.session.events)
        for kind, detail in events:
            (log.warning if kind in _WARNINGS else log.info)("%s", detail)
        self.session.events.clear()
        return events

    def _take_pwm_outputs(self) -> tuple[tuple[int, tuple[int, ...]], ...]:
        outputs = tuple(self.session.pwm_outputs)
        self.session.pwm_outputs.clear()
        return outputs

    def _disarm_and_wait(self) -> bool:
        s = self.session
        s.request_disarm()
        deadline = self._now() + (spec.LIMIT["ACK_RETRIES"] + 1) * _ACK_TIMEOUT_US
        while not s.disarm_acknowledged and s.arming is Arming.DISARMING and s.phase is Phase.CONNECTED:
            self._raise_if_failed()
            if self._unanswered is not None:   # its answer carries the DISARM (lockstep)
                self.command(Command.zero(self._unanswered, s.last_host_cycle))
            pending = s.take_state()
            if pending is not None:
                state = self._reception(pending).state
                self.command(Command.zero(state, s.last_host_cycle))
                continue
            if self._now() >= deadline:
                break
            self._read(self._wait_s(deadline))
            self._tick()
        if not s.disarm_acknowledged:
            log.warning("board: DISARM not acknowledged before closing the link")
        return s.disarm_acknowledged

