"""An external board in realtime (emulator/external_board.py `serve`, emulator/core.py
`await_board`): the board ticks on its own clock and reports each tick on its plant link; here a
scripted plant link stands for it, so the rules are checked without a process or a clock. The
board's grid is followed as its firmware keeps it (a cycle more than a period late restarts it),
a command is dated by the tick that read it, the world starts at the first cycle after the
host's handshake, and no sample is ever stamped in the board's future."""

from __future__ import annotations

import pytest
from emulator_rig import pool_world

from emulator.core import BoardEmulator, Mode
from emulator.external_board import BoardError, ExternalBoard
from protocol import plant_link, spec
from protocol.clock import diff_u32
from protocol.port import LinkKind

U32 = 0xFFFF_FFFF
B0 = 0xFFFF_0000   # the board clock wraps during these runs
NEUTRAL = dict.fromkeys((f"pwm_{k}" for k in range(1, 9)), 1500)
HANDSHAKE_OK = 1


class ScriptedPlantLink:
    """The emulator's end of a plant link, the board's side scripted: `report` queues what the
    board would send; `sent` is what the emulator sent it."""

    host_path = "/dev/null"

    def __init__(self) -> None:
        self.plant_in: list = []
        self.sent: list = []       # what the emulator sent the board
        self.sent_at: list = []    # and when, by `now`
        self.now = lambda: 0
        self.lost = 0              # frames the sequence numbers show lost

    def take(self, name: str, timeout_s: float = 0.0):
        assert name == "PLANT_HELLO"
        return plant_link.make("PLANT_HELLO", plant_link_version=plant_link.PLANT_LINK_VERSION,
                               wire_version=spec.WIRE_VERSION, sw_major=2, sw_minor=0, sw_patch=0,
                               schema_hash=spec.SCHEMA_HASH, plant_hash=plant_link.PLANT_HASH, waits_for_plant=1)

    def plant_send(self, name: str, timeout_s: float = 0.0, **values) -> None:
        self.sent.append(plant_link.make(name, **values))
        self.sent_at.append(self.now())

    def plant_counters(self) -> dict[str, int]:
        return {}

    def plant_frames_lost(self) -> int:
        return self.lost

    def report(self, board_us: int, *, cycle: bool = True, rx_consumed: int = 0, mode=spec.Mode.DISARMED,
               handshake: int = HANDSHAKE_OK, applied: int = 0, pwm: dict | None = None) -> None:
        self.plant_in.append(plant_link.make("OUTPUT", board_time_us=board_us & U32, rx_consumed=rx_consumed,
                                             mode=int(mode), failsafe_reason=0, handshake=handshake,
                                             **(pwm or NEUTRAL)))
        if cycle:
            counters = dict.fromkeys(plant_link.COUNTER_NAMES + ("tick_cycles_last", "tick_cycles_max",
                                                                 "stack_used"), 0)
            counters["cmds_applied"] = applied
            self.plant_in.append(plant_link.make("COUNTERS", **counters))

    def notice(self, rx_end: int, state_time_us: int, host_cycle: int) -> None:
        self.plant_in.append(plant_link.make("RX_FRAME", rx_end=rx_end, msg_id=spec.BY_NAME["THRUSTER_CMD"].id,
                                             seq=0, state_time_us=state_time_us & U32, host_cycle=host_cycle))


class NullHal:
    """The HAL as the board's serve() reads it, with no samples."""

    now_us = 0

    def imu_read(self):
        return None

    pose_read = obstacle_read = imu_read

    def __init__(self) -> None:
        self.pwm: list = []

    def pwm_write(self, pulses) -> None:
        self.pwm.append(pulses)


def board(reply_s: float = 5.0) -> tuple[ExternalBoard, ScriptedPlantLink]:
    link = ScriptedPlantLink()
    b = ExternalBoard(link, NullHal(), pool_world().board_config(LinkKind.SERIAL), realtime=True, reply_s=reply_s)
    return b, link


def test_realtime_starts_with_one_tick_asking_for_the_host_and_the_counters_of_every_cycle():
    """The board's clock starts at the host's first byte (it says nothing to a host not yet there,
    whose open would discard it), and COUNTERS follow every cycle's OUTPUT."""
    b, link = board(reply_s=0.0)
    (tick,) = link.sent
    assert tick.NAME == "TICK"
    assert tick.flags == plant_link.TICK_START_REALTIME | plant_link.TICK_AWAIT_HOST | plant_link.TICK_REPORT_COUNTERS
    assert list(b.serve()) == []   # a board waiting for its host is not silent


def test_the_boards_grid_is_followed_as_its_firmware_keeps_it():
    """Lateness is against the board's own boundary; a cycle more than a period late skips the
    boundaries it missed and restarts the grid at itself (BOARD-CLK-2), as fw.c's cycle() does."""
    b, link = board()
    link.report(B0)                               # the first cycle: the grid's origin
    link.report(B0 + 10_000)
    link.report(B0 + 20_500)                      # 500 us late
    link.report(B0 + 25_000, cycle=False)         # a tick for input: no COUNTERS
    link.report(B0 + 52_000)                      # due at 30 000: skips it and 40 000, 2000 us after 50 000
    link.report(B0 + 62_000)                      # on the new grid
    ticks = list(b.serve())
    assert [(t.cycle, t.cycles, t.late_us, t.skipped) for t in ticks] == [
        (True, 0, 0, 0), (True, 1, 0, 0), (True, 2, 500, 0), (False, 0, 0, 0), (True, 5, 2000, 2), (True, 6, 0, 0)]
    assert [t.board_time_us for t in ticks] == [(B0 + d) & U32 for d in (0, 10_000, 20_500, 25_000, 52_000, 62_000)]


def test_a_cycles_counters_may_come_in_a_later_read():
    b, link = board()
    link.report(B0)
    link.plant_in.pop()                           # its COUNTERS not read yet
    assert list(b.serve()) == []
    link.report(B0 + 10_000)                      # (the COUNTERS of B0 arrived first)
    link.plant_in.insert(0, plant_link.make("COUNTERS", **dict.fromkeys(
        plant_link.COUNTER_NAMES + ("tick_cycles_last", "tick_cycles_max", "stack_used"), 0)))
    assert [(t.cycle, t.cycles) for t in list(b.serve())] == [(True, 0), (True, 1)]


def test_a_command_is_dated_by_the_first_tick_that_read_it():
    b, link = board()
    link.report(B0, mode=spec.Mode.ARMED)
    list(b.serve())
    link.notice(rx_end=40, state_time_us=B0 + 10_000, host_cycle=7)
    link.report(B0 + 10_000, rx_consumed=30, mode=spec.Mode.ARMED)              # read up to 30: not it
    link.report(B0 + 11_200, cycle=False, rx_consumed=40, mode=spec.Mode.ARMED)  # read it
    link.report(B0 + 20_000, rx_consumed=40, mode=spec.Mode.ARMED, applied=1)
    list(b.serve())
    assert (b.last_command.host_cycle, b.last_command.age_us) == (7, 1200)
    assert b.counters.cmds_applied == 1


def test_a_board_that_reports_nonsense_restarts_falls_silent_or_loses_a_frame_fails_the_run():
    b, link = board()
    link.plant_in.append(plant_link.make("COUNTERS", **dict.fromkeys(
        plant_link.COUNTER_NAMES + ("tick_cycles_last", "tick_cycles_max", "stack_used"), 0)))
    with pytest.raises(BoardError, match="COUNTERS without the OUTPUT"):
        list(b.serve())
    b, link = board()
    link.plant_in.append(link.take("PLANT_HELLO"))
    with pytest.raises(BoardError, match="restarted"):
        list(b.serve())
    b, link = board(reply_s=0.0)
    link.report(B0)
    list(b.serve())
    with pytest.raises(BoardError, match="silent"):
        list(b.serve())
    b, link = board()
    link.report(B0)
    link.lost = 1
    with pytest.raises(BoardError, match=r"lost 1 frame\(s\) on the plant link"):
        list(b.serve())


def core_with(link_script) -> tuple[BoardEmulator, ScriptedPlantLink]:
    link = ScriptedPlantLink()
    records: list = []
    core = BoardEmulator(pool_world(), LinkKind.SERIAL, Mode.REALTIME, on_record=records.append,
                         external_board=lambda hal, config: ExternalBoard(link, hal, config, realtime=True),
                         firmware_name="scripted")
    core.records = records
    link.now = lambda: core.now_us
    link_script(link)
    return core, link


def test_the_world_starts_at_the_first_cycle_after_the_hosts_handshake_and_stamps_no_sample_in_its_future():
    """Before the handshake the world is frozen; the cycle that shows it is simulated time 0 at its
    board time. Reports then arrive 50-900 us after the board's tick: a record per cycle at its
    own board time, and every sample sent is stamped at or before the board's clock as it is
    sent (the offset taken from the reports that came soonest)."""
    latency = [50, 900, 300, 120, 700, 60, 400]

    def before_start(link):
        link.report(B0 - 20_000, handshake=0)
        link.report(B0 - 10_000, handshake=0)

    core, link = core_with(before_start)
    assert not core.await_board() and core.now_us == 0
    link.report(B0)
    assert core.await_board()
    true_offset = B0 + latency[0]   # the report of B0 arrived at simulated 0, latency[0] after its tick
    sent_before = len(link.sent)
    for k in range(1, 200):
        board_us = B0 + k * 10_000
        arrival = board_us - true_offset + latency[k % len(latency)]
        # the world runs up to the report's arrival (samples leave as they arrive), then reads it
        for t in range(core.now_us + 1000, arrival, 1000):
            core.advance(t)
        link.report(board_us)
        core.advance(arrival)
    samples = [(at, m) for at, m in zip(link.sent_at[sent_before:], link.sent[sent_before:])
               if m.NAME in ("IMU", "POSE", "OBSTACLE_FIX")]
    assert len(samples) > 300
    ticks = [r for r in core.records if r["record"] == "tick"]
    assert [r["board_time_us"] for r in ticks] == [(B0 + k * 10_000) & U32 for k in range(200)]
    assert [r["tick"] for r in ticks] == list(range(200)) and {r["tick_late_us"] for r in ticks} == {0}
    # The offset is the truth less the soonest report's latency, so a sample sent at simulated s
    # is stamped at or before s + the true offset, the board's clock then.
    assert diff_u32(true_offset & U32, core.hal.clock_start_us) == min(latency)
    assert all(diff_u32(m.meas_time_us, (at + true_offset) & U32) <= 0 for at, m in samples)


def test_a_read_holding_several_ticks_gives_each_its_own_state():
    """A late wake-up reads several ticks at once: each record has its own cycle's counters and
    commands, and the start is the cycle that showed the handshake, not one before it."""
    def script(link):
        link.report(B0 - 10_000, handshake=0)
        link.report(B0)
        link.report(B0 + 10_000, mode=spec.Mode.ARMED, applied=1, rx_consumed=40)
        link.report(B0 + 20_000, mode=spec.Mode.ARMED, applied=3, rx_consumed=120)

    core, _ = core_with(script)
    assert core.await_board()
    ticks = [r for r in core.records if r["record"] == "tick"]
    assert [r["board_time_us"] for r in ticks] == [B0 & U32, (B0 + 10_000) & U32, (B0 + 20_000) & U32]
    assert [r["cmds_applied"] for r in ticks] == [0, 1, 2]
    assert [r["counters"]["firmware"]["cmds_applied"] for r in ticks] == [0, 1, 3]
    assert [r["mode"] for r in ticks] == ["DISARMED", "ARMED", "ARMED"]


class ScriptedBoardOnAClock(ScriptedPlantLink):
    """A board reporting a cycle every 10 ms of a fake clock, which `poll` moves on; the host's
    bytes are read (rx_consumed grows) while `host_speaks(t_s)`; `gone_at_s`: the link closes."""

    def __init__(self, host_speaks, gone_at_s: float | None = None) -> None:
        super().__init__()
        self.clock_ns = 0
        self.host_speaks = host_speaks
        self.gone_at_s = gone_at_s
        self._next_ns = 0
        self._consumed = 0

    def poll(self, timeout_s: float = 0.0) -> None:
        from emulator.board_process import BoardGoneError

        until = self.clock_ns + int(timeout_s * 1e9)
        if self.gone_at_s is not None and until >= self.gone_at_s * 1e9:
            raise BoardGoneError("the plant link closed (end of file)")
        if self._next_ns <= until:
            self.clock_ns = max(self.clock_ns, self._next_ns)
            if self.host_speaks(self.clock_ns * 1e-9):
                self._consumed += 40
            self.report(B0 + self._next_ns // 1000, rx_consumed=self._consumed)
            self._next_ns += 10_000_000
        else:
            self.clock_ns = until


def driven(link: ScriptedBoardOnAClock, **options):
    from emulator.drivers import BoardRealtimeDriver
    from emulator.external_board import BoardNotices

    records: list = []
    core = BoardEmulator(pool_world(), LinkKind.SERIAL, Mode.REALTIME, on_record=records.append,
                         external_board=lambda hal, config: ExternalBoard(link, hal, config, realtime=True,
                                                                         reply_s=0.5),
                         firmware_name="scripted")
    link.now = lambda: core.now_us
    driver = BoardRealtimeDriver(core, BoardNotices(link), clock_ns=lambda: link.clock_ns, **options)
    return driver.run(), records


def test_the_realtime_driver_ends_the_run_when_the_board_has_read_nothing_of_the_host_for_the_grace():
    outcome, records = driven(ScriptedBoardOnAClock(lambda t: t < 1.0), grace_s=0.3, start_grace_s=5.0)
    assert (outcome.ok, outcome.reason) == (True, "host_left"), outcome
    silent = next(r for r in records if r.get("event") == "host_silent")
    assert 1.25e6 <= silent["sim_time_us"] <= 1.35e6
    assert sum(r["record"] == "tick" for r in records) >= 125


def test_the_realtime_driver_ends_the_run_naming_a_board_that_is_gone_or_a_host_that_never_came():
    outcome, _ = driven(ScriptedBoardOnAClock(lambda t: True, gone_at_s=0.5), grace_s=0.3, start_grace_s=5.0)
    assert (outcome.ok, outcome.side, outcome.reason) == (False, "board", "board_failed"), outcome
    assert outcome.message == "board (scripted): gone: the plant link closed (end of file)"
    link = ScriptedBoardOnAClock(lambda t: True)
    link.poll = lambda timeout_s=0.0: setattr(link, "clock_ns", link.clock_ns + int(timeout_s * 1e9))  # a board
    outcome, _ = driven(link, grace_s=0.3, start_grace_s=2.0)                                       # awaiting its host
    assert (outcome.ok, outcome.reason) == (False, "host_never_connected"), outcome


def test_the_plant_links_sequence_numbers_show_a_lost_board_frame():
    import socket

    from emulator.board_process import BoardLink

    ours, board_end = socket.socketpair()
    with ours, board_end:
        link = BoardLink(ours.fileno(), "/dev/null")
        encoder = plant_link.PlantEncoder()
        frames = [encoder.encode(plant_link.make("OUTPUT", board_time_us=k, rx_consumed=0, mode=0, failsafe_reason=0,
                                                 handshake=0, **NEUTRAL)) for k in range(3)]
        board_end.sendall(frames[0] + frames[2])   # the middle one lost on the line
        link.poll(1.0)
        assert [m.board_time_us for m in link.plant_in] == [0, 2]
        assert link.plant_frames_lost() == 1 and link.plant_counters()["seq_lost"] == 1
