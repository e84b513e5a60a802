"""The emulator's edge: the core (emulator/core.py) on a real link, with the waiting and the clocks.

    driver = LockstepDriver(core, link, grace_s=1.0)      # or RealtimeDriver(core, link, ...)
    outcome = driver.run()                                 # until the host leaves, dies or is silent

`run()` waits on the link (wall clock) as the core needs: in lockstep for the host's first bytes
(`start_grace_s`), then for the answer to each STATE that reached the host, or for any host bytes
while there is no STATE stream (`grace_s`); in realtime it ticks at wall-clock 100 Hz. With an
external board in realtime (`BoardRealtimeDriver`) the board ticks on its own clock and the
driver waits on its plant link. A host
silent for the grace period is declared silent, a link that reports the peer gone ends it; the
board then runs on by itself until its watchdogs have acted (`core.settled`), and the outcome
names the side.

In one process (`auvhil sim`), the emulator runs inside the host's reads instead: the host's end
of an in-memory pair calls `run_until_output` whenever it finds nothing to read (its on_starved
hook, transport/memory.py), which steps the core until it has sent the host something or needs
the host's next bytes, and never waits. When the host has closed its end, `run()` finishes the
run (the board's failsafe, the outcome) without waiting either: a closed in-memory end reports
the peer gone at once.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from emulator.core import BoardEmulator, Outcome
from emulator.external_board import BoardError, BoardNotices
from protocol.port import LinkKind
from transport import (ByteLink, FrameLink, LinkError, LinkNotSelectableError, LinkPeerGoneError, LinkTimeoutError,
                       wait_readable)

POLL_S = 0.1
"""Longest single wait on the link, so a stop request (a signal) is seen within this time."""
DRAIN_READS = 64
"""Reads per receive at most, once the first has returned something (bounded work)."""


class LinkEnd:
    """The emulator's end of a byte or frame link, in the core's units: bytes chunks, or
    (id, data) CAN frames with id -1 for any frame that is not a standard data frame."""

    def __init__(self, link: ByteLink | FrameLink) -> None:
        self.link = link
        self.kind = LinkKind.SERIAL if isinstance(link, ByteLink) else LinkKind.CAN
        try:
            link.fileno()
            self.selectable = True
        except LinkNotSelectableError:
            self.selectable = False

    def receive_by(self, timeout_s: float, also: tuple[Any, ...] = ()) -> list[Any]:
        """`receive`, waiting with select()'s microsecond timeout where the link has a descriptor
        (the links' own waits round up to whole milliseconds, too coarse for a 10 ms tick); the
        wait also ends when one of `also` (selectable sources) can be read."""
        if not self.selectable:
            return self.receive(timeout_s)
        if self.link not in wait_readable([self.link, *also], timeout_s):
            return []
        return self.receive(0.0)

    def receive(self, timeout_s: float) -> list[Any]:
        """What the host sent, waiting at most `timeout_s` for the first of it. A link error
        after some input was read is held back for the next call (the link raises it again):
        the host's last bytes before it left are never lost."""
        units, wait = [], timeout_s
        for _ in range(DRAIN_READS):
            try:
                if self.kind is LinkKind.SERIAL:
                    data = self.link.read(wait)
                    if not data:
                        break
                    units.append(data)
                else:
                    frame = self.link.recv(wait)
                    if frame is None:
                        break
                    units.append((frame.arbitration_id if frame.is_standard_data else -1, frame.data))
            except LinkError:
                if not units:
                    raise
                break
            wait = 0.0
        return units

    def send(self, units: list[Any]) -> None:
        """Serial units in one write (what a cycle sends reaches the host together, as it left
        the board back to back), CAN frames one by one."""
        if self.kind is LinkKind.SERIAL:
            self.link.write(b"".join(units))
            return
        for unit in units:
            self.link.send(*unit)


class _Driver:
    def __init__(self, core: BoardEmulator, link: ByteLink | FrameLink, grace_s: float = 1.0,
                 start_grace_s: float = 30.0, should_stop: Callable[[], str | None] = lambda: None) -> None:
        """`should_stop()` returns why the run must stop now (a signal's name), or None. `link`:
        the host's link, or an external board's notices (emulator/external_board.py)."""
        if not (grace_s > 0 and start_grace_s > 0):
            raise ValueError(f"grace periods must be positive, got {grace_s} and {start_grace_s}")
        self.core = core
        self.end = link if isinstance(link, BoardNotices) else LinkEnd(link)
        if isinstance(link, BoardNotices) is not core.external:
            raise ValueError("an external board's core takes its notices (BoardNotices), any other a host link")
        if not core.external and self.end.kind is not core.link_kind:
            raise ValueError(f"the core emulates a {core.link_kind.value} link, the link is {self.end.kind.value}")
        self.grace_s = grace_s
        self.start_grace_s = start_grace_s
        self.should_stop = should_stop
        self.outcome: Outcome | None = None

    def capture_clock(self) -> tuple[int, int]:
        """(simulated time, the board's u32 clock) now, in us: what a capture of this link
        (transport/capture.py) stamps each unit with."""
        now_us = self.sim_time_us()
        return now_us, self.core.hal.board_time(now_us)

    def sim_time_us(self) -> int:
        """Simulated time now (lockstep: the core's clock; nothing moves before the host's first
        bytes, which arrive at 0)."""
        return self.core.now_us

    def _receive(self, timeout_s: float, precise: bool = False, also: tuple[Any, ...] = ()) -> list[Any]:
        """Host units, or [] on a timeout; the host's departure or a broken link is told to the core."""
        try:
            return self.end.receive_by(timeout_s, also) if precise else self.end.receive(timeout_s)
        except LinkError as err:
            self._lost(err)
        return []

    def _send(self, units: list[Any]) -> None:
        if not units or self.core.host_is_lost:  # nobody to talk to (and a full buffer would block)
            return
        try:
            self.end.send(units)
        except LinkError as err:
            self._lost(err)

    def _lost(self, err: LinkError) -> None:
        # Neither the link's name (a pty's path differs from run to run) nor how the OS told that
        # the peer left (end of file, EIO, a hang-up: a race) goes in the log: it stays deterministic.
        what = str(err).removeprefix(f"{self.end.link.name}: ")
        if isinstance(err, LinkPeerGoneError):
            self.core.host_lost("host_gone", "the link closed")
        elif isinstance(err, LinkTimeoutError):
            self.core.host_lost("host_silent", f"stopped reading: {what}")
        else:
            self.core.host_lost("link_error", what)

    def _stopped(self) -> bool:
        why = self.should_stop()
        if why is None:
            return False
        self.core.stop(why)
        self.outcome = Outcome(False, "stopped", f"stopped by {why}")
        return True


class LockstepDriver(_Driver):
    """Lockstep: the core's clock moves only when what it waits for has come (docs/FIL.md)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._waiting_since: float | None = None

    def run_until_output(self) -> None:
        """The in-memory hook: step until the host has something to read or the core needs the
        host's next bytes; never wait."""
        self._pump(wait=False)

    def run(self) -> Outcome:
        """Step until the run ends; wait on the link (wall clock) for what the core needs."""
        try:
            self._pump(wait=True)
        except BoardError as err:  # an external board failed: nothing drives the plant any more
            self.core.board_failed(str(err))
            self.outcome = self.core.outcome()
        return self.outcome

    def _pump(self, wait: bool) -> None:
        core = self.core
        while self.outcome is None:
            if wait and self._stopped():
                return
            if core.settled:
                self.outcome = core.outcome()
                return
            need = core.wait_for
            if need is not None:
                units = self._receive(POLL_S if wait else 0.0)
                if units:
                    self._waiting_since = None
                    core.host_input(units)
                    continue
                if not wait:
                    return
                self._check_grace(need)
                continue
            core.step()
            output = core.take_output()
            self._send(output)
            if output and not wait:
                return

    def _check_grace(self, need: str) -> None:
        now = time.monotonic()
        if self._waiting_since is None:
            self._waiting_since = now
            return
        core = self.core
        waited = now - self._waiting_since
        if need == "connect":
            if waited >= self.start_grace_s:
                self.outcome = Outcome(False, "host_never_connected",
                                       f"host: sent nothing within the start-up grace of {self.start_grace_s:g} s",
                                       "host")
        elif need == "rest":
            if waited >= self.grace_s:
                self._waiting_since = None
                core.waive_partial()
        elif waited >= self.grace_s:
            what = (f"no answer to the STATE of board time {core.awaited_state_us} us"
                    if need == "answer" else "no bytes while the board had no STATE stream (not handshaken)")
            self._waiting_since = None
            core.host_lost("host_silent", f"silent for {self.grace_s:g} s of wall-clock time ({what})")


class _WallClockDriver(_Driver):
    """A realtime driver: simulated time is the wall clock's since the start (`_t0_ns`)."""

    def __init__(self, *args, clock_ns: Callable[[], int] = time.monotonic_ns, host_return_s: float = 0.0,
                 **kwargs) -> None:
        """`host_return_s`: after the host has gone, wait this long (wall clock) for a new host
        (a restarted host process), the board running on alone."""
        super().__init__(*args, **kwargs)
        self._clock_ns = clock_ns
        self.host_return_s = host_return_s
        self._t0_ns: int | None = None
        self._lost_ns: int | None = None   # when the wait for a new host began

    def sim_time_us(self) -> int:
        """Wall-clock time since the start, not the core's last advance: a unit read between two
        ticks is stamped when it was read."""
        return 0 if self._t0_ns is None else max((self._clock_ns() - self._t0_ns) // 1000, self.core.now_us)

    def _await_start(self, poll: Callable[[], Any], waiting_for: str) -> tuple[Any, Outcome | None]:
        """Before the start: `poll()` (one wait on the link) until it gives something true, which
        starts the wall clock (`_t0_ns`) and is returned; else the outcome that ends the run:
        stopped, the host gone before it spoke, or the start-up grace over ("host: `waiting_for`")."""
        started_ns = self._clock_ns()
        while True:
            if self._stopped():
                return None, self.outcome
            got = poll()
            if got:
                self._t0_ns = self._clock_ns()
                return got, None
            if self.core.settled:  # the link reported the host gone before it spoke
                return None, self.core.outcome()
            if (self._clock_ns() - started_ns) * 1e-9 >= self.start_grace_s:
                return None, Outcome(False, "host_never_connected", f"host: {waiting_for} within the start-up "
                                     f"grace of {self.start_grace_s:g} s", "host")

    def _host_came_back(self) -> bool:
        """With host_return_s: while the host is lost, whether a new one has come (`_new_host`;
        then the core is told); past host_return_s the loss is final and the run ends as without."""
        core = self.core
        if (not self.host_return_s or not core.host_is_lost or not self._return_possible()
                or core.outcome().ok):   # a host that disarmed and left ended the run: nobody comes back
            self._lost_ns = None
            return False
        now = self._clock_ns()
        if self._lost_ns is None:
            self._lost_ns = now
        if (now - self._lost_ns) * 1e-9 >= self.host_return_s:
            self.host_return_s = 0.0   # waited long enough: this loss is final
            self._lost_ns = None
            return False
        if not self._new_host():
            return False
        self._lost_ns = None
        core.host_returned()
        return True

    def _return_possible(self) -> bool:
        """Whether this link can tell a new host (after a restart) at all."""
        return True

    def _new_host(self) -> bool:
        raise NotImplementedError


class RealtimeDriver(_WallClockDriver):
    """Realtime: wall-clock 100 Hz ticks; the firmware also ticks whenever host bytes arrive (the
    host's first bytes arrive at simulated 0; a new host comes back on a pty link only).
    `positioning`: a real positioning system's endpoint (emulator/positioning_endpoint.py) whose
    bytes reach the board's positioning UART when they arrive, and which gets what the board
    writes there (the core was made with external_positioning)."""

    def __init__(self, *args, positioning: Any = None, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.positioning = positioning
        self._also = () if positioning is None else (positioning,)

    def run(self) -> Outcome:
        core = self.core
        units, ended = self._await_start(lambda: self._receive(POLL_S), "sent nothing")
        if ended is not None:
            return ended
        core.host_input(units, 0)
        last_input_ns = t0 = self._t0_ns
        while True:
            if self._stopped():
                return self.outcome
            now_us = (self._clock_ns() - t0) // 1000
            core.advance(now_us)
            self._positioning_io(t0)
            self._send(core.take_output(now_us))
            if self._host_came_back():
                last_input_ns = self._clock_ns()
                continue
            if core.settled and self._lost_ns is None:
                return core.outcome()
            if (self._clock_ns() - last_input_ns) * 1e-9 >= self.grace_s:
                core.host_lost("host_silent", f"silent for {self.grace_s:g} s")
            wait_s = min(max((core.next_event_us() * 1000 - (self._clock_ns() - t0)) * 1e-9, 0.0), POLL_S)
            if core.host_is_lost:  # nothing more to read: the board runs on by itself
                if self._also:
                    wait_readable(self._also, wait_s)
                else:
                    time.sleep(wait_s)
                continue
            units = self._receive(wait_s, precise=True, also=self._also)
            if units:
                arrived_ns = self._clock_ns()
                last_input_ns = arrived_ns
                core.advance((arrived_ns - t0) // 1000)
                core.host_input(units, core.now_us)

    def _return_possible(self) -> bool:
        return hasattr(self.end.link, "wait_for_peer")

    def _new_host(self) -> bool:
        """A new host has spoken on the link."""
        try:
            return self.end.link.wait_for_peer(0.0)
        except LinkError:
            return False

    def _positioning_io(self, t0: int) -> None:
        """What the positioning system sent reaches the board now; what the board wrote leaves."""
        if self.positioning is None:
            return
        core = self.core
        data = self.positioning.read()
        if data:
            core.advance((self._clock_ns() - t0) // 1000)
            core.positioning_input(data, core.now_us)
            core.advance(core.now_us)  # the firmware reads it at once
        for chunk in core.take_positioning_output():
            self.positioning.write(chunk)


class BoardRealtimeDriver(_WallClockDriver):
    """Realtime with an external board (docs/FIRMWARE.md, "Realtime with an external board"): the
    board ticks on its own clock, so the driver only keeps the world at wall-clock time, waking
    when a sample arrives or the board reports (its plant link readable). The host link is the
    board's: the host is silent when the board has read none of its bytes for the grace period,
    and back (`host_return_s`, after a restarted host process) when it reads some again."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        if not self.core.external:
            raise ValueError("BoardRealtimeDriver drives an external board's core")
        self._lost_heard_us = 0

    def run(self) -> Outcome:
        try:
            return self._run()
        except BoardError as err:   # nothing drives the plant any more
            self.core.board_failed(str(err))
            return self.core.outcome()

    def _run(self) -> Outcome:
        core = self.core
        _, ended = self._await_start(lambda: self.end.poll(POLL_S) or core.await_board(),
                                     "no handshake with the board")
        if ended is not None:
            return ended
        while True:
            if self._stopped():
                return self.outcome
            now_us = self.sim_time_us()
            core.advance(now_us)
            if self._host_came_back():
                continue
            if core.settled and self._lost_ns is None:
                return core.outcome()
            if not core.host_is_lost and now_us - core.host_heard_us >= self.grace_s * 1e6:
                core.host_lost("host_silent", f"silent for {self.grace_s:g} s (the board read none of its bytes)")
                self._lost_heard_us = core.host_heard_us   # a new host is one the board reads after this
            wait_ns = core.next_event_us() * 1000 - (self._clock_ns() - self._t0_ns)
            self.end.poll(min(max(wait_ns * 1e-9, 0.0), POLL_S))

    def _new_host(self) -> bool:
        """The board has read bytes of a host since the old one was lost."""
        return self.core.host_heard_us != self._lost_heard_us
