"""The POSIX program (build/fw/host/auvhil-fw) driven as the emulator will drive it: the host link
on a pty, the plant link on a socket, lockstep TICKs. The session is the one the QEMU test flies
too: handshake (BOARD-HS-1, BOARD-HS-2), ARM refused before a heartbeat (BOARD-ARM-3), +-60 N
clamped and counted (BOARD-CMD-6, BOARD-CMD-7), a silent host driving every output neutral within
CMD_TIMEOUT_MS plus one tick (BOARD-WD-2). Two runs give the same bytes, and the Python stub fed
the same bytes, samples and tick times writes the same bytes to the host."""

from __future__ import annotations

import os
import subprocess
import time
from contextlib import contextmanager

from bench.fw_board import LockstepHost, replay_stub
from emulator.board_process import BoardLink, posix_board
from cfirmware import ROOT, build

from protocol import handshake, plant_link, spec
from protocol.clock import diff_u32
from protocol.codec import CODECS_BY_NAME, make
from protocol.framing import StreamDecoder
from protocol.port import SerialPort

PROGRAM = ROOT / "build" / "fw" / "host" / "auvhil-fw"
CMD_TIMEOUT_US = spec.LIMIT["CMD_TIMEOUT_MS"] * 1000
ARMED_AT, COMMANDS_UNTIL, CYCLES = 30, 80, 100
U32 = 0xFFFF_FFFF


@contextmanager
def board_program():
    build()
    with posix_board(PROGRAM) as board:
        yield board


def script(k: int, state_time_us: int) -> list:
    """The host of the session: HELLO, an early ARM, heartbeats, ARM, +-60 N, then silence."""
    frames = []
    if k == 5:
        frames.append(handshake.hello(spec.Role.HOST, (0, 1, 0)))
    if k == 6:
        frames.append(make("ARM", action=spec.ArmAction.ARM))  # before any heartbeat: refused
    if 7 <= k < COMMANDS_UNTIL and k % 10 == 7:
        frames.append(make("HEARTBEAT", uptime_ms=k * 10, mode=spec.Mode.DISARMED))
    if k == ARMED_AT:
        frames.append(make("ARM", action=spec.ArmAction.ARM))
    if ARMED_AT < k < COMMANDS_UNTIL:
        frames.append(make("THRUSTER_CMD", state_time_us=state_time_us, host_cycle=k,
                           **{f"thrust_{j + 1}": (60.0 if j % 2 == 0 else -60.0) for j in range(8)}))
    return frames


def fly(link: BoardLink) -> LockstepHost:
    hello = link.take("PLANT_HELLO")
    assert (hello.plant_link_version, hello.schema_hash, hello.plant_hash) == (
        plant_link.PLANT_LINK_VERSION, spec.SCHEMA_HASH, plant_link.PLANT_HASH)
    session = LockstepHost(link)
    for k in range(CYCLES):
        session.cycle(k, script(k, session.t))
    session.tick(session.t, flags=plant_link.TICK_REPORT_COUNTERS)
    session.counters = link.take("COUNTERS")
    link.drain_host()
    return session


def check_session(session: LockstepHost) -> None:
    messages = session.host_messages()
    names = [m.NAME for m in messages]
    assert names[0] == "HELLO"  # the board's announce, before any host frame (BOARD-HS-1)
    replies = [m for m in messages if m.NAME == "HELLO"]
    assert all(h.role == spec.Role.BOARD and h.schema_hash == spec.SCHEMA_HASH for h in replies)
    acks = [m for m in messages if m.NAME == "ACK"]
    assert [a.code for a in acks] == [spec.AckCode.NO_HEARTBEAT, spec.AckCode.ACCEPTED]
    assert names.count("STATE") >= CYCLES - 7  # every cycle from the handshake on
    armed = [o for o in session.outputs if o.mode == spec.Mode.ARMED]
    assert {tuple(getattr(o, f"pwm_{j}") for j in range(1, 9)) for o in armed} >= {(1830, 1100) * 4}
    c = session.counters
    assert c.cmds_applied == COMMANDS_UNTIL - ARMED_AT - 1 and c.clipped_outputs == 8 * c.cmds_applied
    # the last command answers the state of cycle COMMANDS_UNTIL - 1 and applies LATENCY_US later
    last_applied = session.ticks[0][0] + (COMMANDS_UNTIL - 1) * spec.CYCLE_MS * 1000 + session.LATENCY_US
    assert any(o.board_time_us == last_applied and o.pwm_1 == 1830 for o in session.outputs)
    neutral = min(o.board_time_us for o in session.outputs
                  if o.board_time_us > last_applied and o.pwm_1 == 1500)
    assert CMD_TIMEOUT_US <= neutral - last_applied <= CMD_TIMEOUT_US + spec.CYCLE_MS * 1000
    assert session.outputs[-1].failsafe_reason == spec.FailsafeReason.CMD_TIMEOUT


def replay_through_the_stub(session: LockstepHost) -> bytes:
    """The Python stub on a fake HAL, fed what the board was fed, at the same ticks."""
    return replay_stub(session)[0]


def test_the_program_flies_the_session_in_lockstep():
    with board_program() as (_, link):
        session = fly(link)
    check_session(session)
    assert link.plant_rejects == 0


def test_two_runs_give_the_same_bytes_and_the_stub_gives_them_too():
    runs = []
    for _ in range(2):
        with board_program() as (_, link):
            runs.append(fly(link))
    first, second = runs
    assert bytes(first.link.host_rx) == bytes(second.link.host_rx)
    assert first.outputs == second.outputs
    assert replay_through_the_stub(first) == bytes(first.link.host_rx)


def test_bad_arguments_and_unopenable_links_are_clear_errors():
    build()
    out = subprocess.run([str(PROGRAM), "--host"], capture_output=True, text=True)
    assert out.returncode == 2 and "usage: auvhil-fw" in out.stderr
    out = subprocess.run([str(PROGRAM), "--host", "/nonexistent/tty", "--plant", "pty"], capture_output=True, text=True)
    assert out.returncode == 1 and out.stderr.startswith("auvhil-fw: --host: ") and "No such file" in out.stderr


def test_garbage_and_a_tick_back_in_time_on_the_plant_link_are_counted_and_the_board_keeps_ticking():
    with board_program() as (_, link):
        link.take("PLANT_HELLO")
        session = LockstepHost(link)
        session.tick(session.t)
        os.write(link.plant_fd, b"\xa5\x5a\x01\x41\x00\xff" + bytes(range(40)))  # noise: framing counts it
        session.link.plant_send("OUTPUT", board_time_us=0, rx_consumed=0, mode=0, failsafe_reason=0, handshake=0,
                                **{f"pwm_{j}": 1500 for j in range(1, 9)})  # a board->emulator message, sent in
        session.tick(session.t + 10_000, flags=plant_link.TICK_REPORT_COUNTERS)
        assert link.take("COUNTERS").plant_rejects == 2  # the bad frame and the OUTPUT
        link.plant_send("TICK", board_time_us=session.t, rx_horizon=0, flags=plant_link.TICK_REPORT_COUNTERS)
        assert link.take("OUTPUT").board_time_us == session.t + 10_000  # time never runs back: refused
        session.tick(session.t + 20_000, flags=plant_link.TICK_REPORT_COUNTERS)
        assert link.take("COUNTERS").plant_rejects == 3


def fly_realtime(link: BoardLink) -> None:
    """A first TICK with TICK_START_REALTIME: the board runs on its own clock, answers HELLO,
    streams STATE every 10 ms of board time once IMU and positioning samples arrive (stamped from
    its OUTPUT's board time)."""
    host = SerialPort(spec.HOST)
    assert link.take("PLANT_HELLO").waits_for_plant == 1
    link.plant_send("TICK", board_time_us=0, rx_horizon=0, flags=plant_link.TICK_START_REALTIME)
    board_now = link.take("OUTPUT", timeout_s=5).board_time_us  # the first realtime cycle
    for unit in host.encode(handshake.hello(spec.Role.HOST, (0, 1, 0))):
        link.host_write(unit)
    deadline = time.monotonic() + 1.5
    k = 0
    while time.monotonic() < deadline:
        output = link.take("OUTPUT")
        board_now = output.board_time_us
        link.plant_send("IMU", meas_time_us=board_now, roll=0.0, pitch=0.0, yaw=0.1, p=0.0, q=0.0, r=0.0)
        link.plant_send("POSE", meas_time_us=board_now, north=1.0, east=2.0, down=0.5, yaw=0.1)
        if k % 10 == 0:
            for unit in host.encode(CODECS_BY_NAME["HEARTBEAT"].cls(uptime_ms=k, mode=0)):
                link.host_write(unit)
        k += 1
    link.drain_host()
    messages = [r.message for r in StreamDecoder().feed(bytes(link.host_rx))]
    hellos = [m for m in messages if m.NAME == "HELLO"]
    assert hellos and all(h.role == spec.Role.BOARD and h.schema_hash == spec.SCHEMA_HASH for h in hellos)
    states = [m for m in messages if m.NAME == "STATE"]
    assert len(states) > 20 and any(s.flags & spec.StateFlags.STATE_VALID for s in states)
    # The 100 Hz loop keeps its phase: a late tick (a loaded machine, QEMU's vCPU) delays one STATE,
    # not the ones after it. Wide margins: this is wall-clock time.
    gaps = sorted((b.board_time_us - a.board_time_us) & U32 for a, b in zip(states, states[1:]))
    span = (states[-1].board_time_us - states[0].board_time_us) & U32
    assert 8_000 <= gaps[len(gaps) // 2] <= 12_000 and abs(span / (len(states) - 1) - 10_000) < 500


def test_the_program_runs_in_realtime_on_its_own_clock():
    with board_program() as (_, link):
        fly_realtime(link)


def test_a_board_started_to_await_its_host_says_nothing_until_the_host_speaks():
    """TICK_AWAIT_HOST: realtime from the host's first byte. Before it the board is silent on both
    links (a HELLO announced into a link nobody has opened would be discarded by the host's open);
    the first tick boots the firmware with the host's HELLO waiting, and its first frames are that
    cycle's STATE and the HELLO reply."""
    with board_program() as (_, link):
        link.take("PLANT_HELLO")
        link.plant_send("TICK", board_time_us=0, rx_horizon=0, flags=plant_link.TICK_START_REALTIME
                        | plant_link.TICK_AWAIT_HOST | plant_link.TICK_REPORT_COUNTERS)
        deadline = time.monotonic() + 0.3
        while time.monotonic() < deadline:
            link.poll(0.05)
        assert not link.plant_in and not link.host_rx
        (hello,) = SerialPort(spec.HOST).encode(handshake.hello(spec.Role.HOST, (0, 1, 0)))
        link.host_write(hello)
        first = link.take("OUTPUT", timeout_s=5)
        assert first.rx_consumed == len(hello) and first.handshake == 1
        link.take("COUNTERS")
        deadline = time.monotonic() + 0.1
        while time.monotonic() < deadline:
            link.poll(0.05)
        link.drain_host()
    names = [m.NAME for m in (r.message for r in StreamDecoder().feed(bytes(link.host_rx)))]
    assert names[:2] == ["STATE", "HELLO"]   # the first cycle's: nothing announced before the host spoke


def test_in_realtime_the_board_reports_every_cycle_with_its_counters_and_dates_the_host_frames_it_reads():
    """What the emulator's realtime driver reads (docs/FIRMWARE.md, "Realtime with an external
    board"): started with TICK_REPORT_COUNTERS, COUNTERS follows the OUTPUT of every cycle and
    only a cycle's; every complete host frame is announced (RX_FRAME with its end), and the tick
    that reads it sends OUTPUT with rx_consumed at that end, between two cycles."""
    with board_program() as (_, link):
        link.take("PLANT_HELLO")
        link.plant_send("TICK", board_time_us=0, rx_horizon=0,
                        flags=plant_link.TICK_START_REALTIME | plant_link.TICK_REPORT_COUNTERS)
        link.take("OUTPUT", timeout_s=5)
        link.take("COUNTERS")
        time.sleep(0.105)   # off the boundary: the HELLO is read by a tick of its own
        (hello,) = SerialPort(spec.HOST).encode(handshake.hello(spec.Role.HOST, (0, 1, 0)))
        link.host_write(hello)
        deadline = time.monotonic() + 0.5
        while time.monotonic() < deadline:
            link.poll(0.05)
        reports = list(link.plant_in)
    names = [m.NAME for m in reports]
    cycles = [reports[k] for k, name in enumerate(names) if name == "OUTPUT" and names[k + 1:k + 2] == ["COUNTERS"]]
    assert all(names[k - 1] == "OUTPUT" for k, name in enumerate(names) if name == "COUNTERS")
    steps = [(b.board_time_us - a.board_time_us) & U32 for a, b in zip(cycles, cycles[1:])]
    span = (cycles[-1].board_time_us - cycles[0].board_time_us) & U32
    assert len(cycles) >= 40 and 9_000 <= sorted(steps)[len(steps) // 2] <= 11_000, steps
    assert abs(span / (len(cycles) - 1) - 10_000) < 500, steps   # wall-clock time: wide margins
    (notice,) = [m for m in reports if m.NAME == "RX_FRAME"]
    assert (notice.msg_id, notice.rx_end) == (spec.BY_NAME["HELLO"].id, len(hello))
    read = next(m for m in reports if m.NAME == "OUTPUT" and m.rx_consumed == notice.rx_end)
    assert read not in cycles and read.handshake == 1   # its own tick, which answered the HELLO
    after = [c.handshake for c in cycles if 0 < diff_u32(c.board_time_us, read.board_time_us) < 100_000]
    assert after and set(after) == {1}   # (until HEARTBEAT_TIMEOUT_MS without a heartbeat ends the session)
