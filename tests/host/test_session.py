"""The host's lifecycle rules (docs/PROTOCOL.md section 5, HOST-*), on the pure session with a
scripted board: messages and host time in, frames out; no link, no clock."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from host.board import BoardRefusedError, Command, TimeMode
from host.session import SLEW_US, Arming, HostSession, Phase
from protocol import spec
from protocol.codec import codec_of, make
from protocol.handshake import hello
from protocol.port import LinkKind, make_port
from protocol.spec import AckCode, ArmAction, FailsafeReason, Mode, Role, StateFlags

MS = 1000
VALID = StateFlags.STATE_VALID


class ScriptedBoard:
    """The board's side of the wire, by hand: encodes what a board would send and decodes what
    the session sent."""

    def __init__(self, session: HostSession) -> None:
        self.session = session
        self.port = make_port(session.kind, spec.BOARD)
        self.sent: list = []          # every message the session sent, decoded
        self._seqs: dict[int, int] = {}

    def send(self, message, at_us: int) -> None:
        for unit in self.port.encode(message):
            self.session.feed(unit, at_us, 0)

    def take(self, units) -> list:
        """Decode what the session produced; returns the messages (their numbers: seq_of)."""
        out = []
        for unit in units:
            for r in self.port.feed(unit, 0):
                self._seqs[id(r.message)] = r.seq
                out.append(r.message)
        self.sent += out
        return out

    def hello(self, at_us: int, **changes) -> None:
        self.send(dataclasses.replace(hello(Role.BOARD, (2, 0, 0)), **changes), at_us)

    def state(self, at_us: int, board_time_us: int, flags=VALID, x=(1.0, 2.0, 0.5)) -> None:
        values = dict(zip(("x", "y", "z"), x))
        self.send(make("STATE", board_time_us=board_time_us & 0xFFFF_FFFF, cmd_cycle=0, flags=int(flags),
                       phi=0.0, theta=0.0, psi=0.0, u=0.0, v=0.0, w=0.0, p=0.0, q=0.0, r=0.0, **values), at_us)

    def heartbeat(self, at_us: int, uptime_ms: int, mode=Mode.DISARMED) -> None:
        self.send(make("HEARTBEAT", uptime_ms=uptime_ms, mode=mode), at_us)

    def ack(self, at_us: int, request, code=AckCode.ACCEPTED) -> None:
        self.send(make("ACK", request_id=request.ID, request_seq=self.seq_of(request), code=code), at_us)

    def seq_of(self, message) -> int:
        return self._seqs[id(message)]


def names(messages) -> list[str]:
    return [codec_of(m).spec.name for m in messages]


def connected(mode=TimeMode.REALTIME, kind=LinkKind.SERIAL, **options):
    session = HostSession(kind, mode, **options)
    board = ScriptedBoard(session)
    board.take(session.start(0))
    board.state(1 * MS, 0, flags=StateFlags(0))
    board.hello(1 * MS)
    return session, board


def answer(session, board, now_us, thrust=np.zeros(8), host_cycle=1):
    pending = session.take_state()
    assert pending is not None
    return board.take(session.answer(Command(np.asarray(thrust, float), pending.board_time_us, host_cycle),
                                              now_us))


def test_hello_repeats_until_answered_and_other_frames_wait():
    """HOST-HS-1: HELLO every HELLO_RETRY_MS until a compatible board HELLO; every other frame
    is ignored until then."""
    session = HostSession(LinkKind.SERIAL, TimeMode.REALTIME)
    board = ScriptedBoard(session)
    first = board.take(session.start(0))
    assert names(first) == ["HELLO", "HEARTBEAT"]   # the first write (docs/FIL.md)
    assert board.take(session.idle_output(199 * MS)) == []
    assert names(board.take(session.idle_output(200 * MS))) == ["HELLO", "HEARTBEAT"]
    board.send(make("STATUS", mode=Mode.ARMED, failsafe_reason=0, obstacle_mask=0, cmds_applied=1, cmds_ignored=0,
                    late_cmds=0, stale_cmds=0, clipped_outputs=0, failsafe_count=0, pose_fixes=0, sensor_rejects=0),
               210 * MS)
    assert session.status == {} and session.phase is Phase.CONNECTING
    board.hello(220 * MS)
    assert session.phase is Phase.CONNECTED and session.counters.sessions == 1


@pytest.mark.parametrize("changes, named", [
    ({"schema_hash": 0x12345678}, "schema hash 0x12345678, this side has 0x%08X" % spec.SCHEMA_HASH),
    ({"wire_version": 3}, "wire version 3"),
    ({"n_thrusters": 6}, "6 thrusters"),
])
def test_an_incompatible_board_is_refused_naming_both_sides(changes, named):
    """HOST-HS-2, HOST-HS-3: both sides' versions and schema hashes named; nothing more sent."""
    session = HostSession(LinkKind.SERIAL, TimeMode.REALTIME)
    board = ScriptedBoard(session)
    board.take(session.start(0))
    board.hello(5 * MS, **changes)
    assert session.phase is Phase.REFUSED
    assert isinstance(session.error, BoardRefusedError)
    text = str(session.error)
    assert named in text and "board: board software 2.0.0" in text
    assert f"host: host software" in text and f"schema 0x{spec.SCHEMA_HASH:08X}" in text
    assert board.take(session.idle_output(1000 * MS)) == []


def test_a_foreign_hello_is_ignored():
    session = HostSession(LinkKind.SERIAL, TimeMode.REALTIME)
    board = ScriptedBoard(session)
    board.take(session.start(0))
    board.send(hello(Role.HOST, (9, 9, 9)), 5 * MS)   # our own HELLO looped back
    assert session.phase is Phase.CONNECTING and session.counters.foreign_hellos == 1


def test_an_accepted_hello_forgets_the_board_streams_time_sync_and_obstacles():
    """HOST-HS-4: a board that restarted its counters is not taken for duplicates."""
    session, board = connected()
    for k in range(5):
        board.state((10 + 10 * k) * MS, (10 + 10 * k) * MS)
    board.send(make("OBSTACLE", meas_time_us=50 * MS, slot=1, shape=spec.ObstacleShape.SPHERE, semi_a=0.3, semi_b=0.3,
                    semi_c=0.3, exp_p=1.0, exp_q=1.0, exp_r=1.0, x=1.0, y=1.0, z=1.0, vx=0.0, vy=0.0, vz=0.0), 55 * MS)
    assert session.obstacles.entries
    session.take_state()
    board.port = make_port(LinkKind.SERIAL, spec.BOARD)    # a rebooted board: its counters at 0 again
    board.hello(260 * MS)                                   # while connected: a reset (HOST-RST-1)
    assert session.phase is Phase.CONNECTING and not session.obstacles.entries
    board.state(261 * MS, 0, flags=StateFlags(0))
    board.hello(261 * MS)
    assert session.phase is Phase.CONNECTED and session.counters.sessions == 2
    assert session.take_state() is not None                 # seq 0 again: accepted, not a duplicate
    assert session.port.counters().seq_duplicate == 0


def test_heartbeats_start_at_the_handshake_and_keep_their_period():
    """HOST-HB-1: the first at once, then every HEARTBEAT_PERIOD_MS, armed or not."""
    session, board = connected(auto_arm=False)
    times = []
    for k in range(40):
        now = (1 + 10 * k) * MS
        board.state(now, now, flags=StateFlags(0))
        board.heartbeat(now, now // MS)
        if "HEARTBEAT" in names(answer(session, board, now, host_cycle=k + 1)):
            times.append(now)
    assert times[0] == 1 * MS and np.all(np.diff(times) == 100 * MS)


def test_no_board_heartbeat_means_the_board_is_lost():
    """HOST-HB-2: no board HEARTBEAT for HEARTBEAT_TIMEOUT_MS: restart the handshake."""
    session, board = connected()
    for k in range(1, 40):
        board.state(k * 10 * MS, k * 10 * MS)
        session.take_state()
        session.poll(k * 10 * MS)
        if session.phase is not Phase.CONNECTED:
            break
    assert session.phase is Phase.CONNECTING and k * 10 >= spec.LIMIT["HEARTBEAT_TIMEOUT_MS"]
    assert "HEARTBEAT_TIMEOUT_MS" in session.events[-1].detail


def run_until_arm(session, board, start_ms=10, cycles=20, flags=VALID):
    """Answer states every 10 ms until an ARM goes out; returns (time, ARM message) or None."""
    for k in range(cycles):
        now = (start_ms + 10 * k) * MS
        board.state(now, now, flags=flags)
        board.heartbeat(now, now // MS)
        for message in answer(session, board, now, host_cycle=k + 1):
            if codec_of(message).spec.name == "ARM" and message.action == ArmAction.ARM:
                return now, message
    return None


def test_arm_only_after_handshake_heartbeat_and_a_valid_state():
    """HOST-ARM-1."""
    session, board = connected()
    assert run_until_arm(session, board, flags=StateFlags(0)) is None   # never while the estimate is invalid
    found = run_until_arm(session, board, start_ms=300)
    assert found is not None
    heartbeats = [m for m in board.sent if codec_of(m).spec.name == "HEARTBEAT"]
    assert heartbeats                                     # a heartbeat went first
    assert session.arming is Arming.ARMING


def test_unanswered_arm_is_resent_with_a_new_number_then_the_link_is_lost():
    """HOST-ARM-2 (resend after ACK_TIMEOUT_MS with a new sequence number, ACK_RETRIES times),
    HOST-ARM-3 (then the link is lost: restart the handshake)."""
    session, board = connected()
    sent_at, first = run_until_arm(session, board)
    arms = [(sent_at, board.seq_of(first))]
    now = sent_at
    while session.phase is Phase.CONNECTED and now < sent_at + 2000 * MS:
        now += 10 * MS
        board.state(now, now)
        board.heartbeat(now, now // MS)
        session.poll(now)
        if session.phase is not Phase.CONNECTED:
            break
        for message in answer(session, board, now):
            if codec_of(message).spec.name == "ARM":
                arms.append((now, board.seq_of(message)))
    assert len(arms) == 1 + spec.LIMIT["ACK_RETRIES"]
    assert len({seq for _, seq in arms}) == len(arms)           # every resend a new number
    assert all(b - a == spec.LIMIT["ACK_TIMEOUT_MS"] * MS for (a, _), (b, _) in zip(arms, arms[1:]))
    assert session.phase is Phase.CONNECTING and "HOST-ARM-3" in session.events[-1].detail


def test_an_ack_to_an_earlier_copy_of_the_arm_counts():
    session, board = connected()
    sent_at, first = run_until_arm(session, board)
    for k in range(1, 12):
        board.state(sent_at + k * 10 * MS, sent_at + k * 10 * MS)
        answer(session, board, sent_at + k * 10 * MS)      # the ARM is resent at +100 ms
    board.ack(sent_at + 115 * MS, first)                    # the answer to the first copy, late
    assert session.arming is Arming.ARMED


@pytest.mark.parametrize("code, then", [
    (AckCode.STATE_INVALID, "retry"), (AckCode.NO_HEARTBEAT, "retry"), (AckCode.NOT_HANDSHAKEN, "restart"),
    (AckCode.FAILSAFE_ACTIVE, "refused"), (AckCode.BAD_VALUE, "refused"),
])
def test_a_nack_ends_the_attempt_at_once(code, then):
    """HOST-ARM-2: a NACK is final; the host tries again only when the condition changed."""
    session, board = connected()
    sent_at, arm = run_until_arm(session, board)
    board.ack(sent_at + 5 * MS, arm, code)
    assert session.arming is Arming.DISARMED and session.counters.nacks[code] == 1
    if then == "restart":
        assert session.phase is Phase.CONNECTING
        return
    if then == "refused":
        assert isinstance(session.error, BoardRefusedError) and code.name in str(session.error)
        assert run_until_arm(session, board, start_ms=sent_at // MS + 10) is None
        return
    again = run_until_arm(session, board, start_ms=sent_at // MS + 10)
    assert again is not None and again[0] > sent_at + 10 * MS   # not in the very next cycle
    if code is AckCode.NO_HEARTBEAT:
        assert "HEARTBEAT" in names(board.sent[board.sent.index(arm) + 1:])


def arm(session, board, start_ms=10):
    sent_at, message = run_until_arm(session, board, start_ms=start_ms)
    board.state(sent_at + 10 * MS, sent_at + 10 * MS, flags=VALID | StateFlags.ARMED)
    board.ack(sent_at + 10 * MS, message)
    assert session.active
    return sent_at + 10 * MS


def test_commands_echo_the_state_time_and_are_zero_unless_active():
    """HOST-CMD-1."""
    session, board = connected()
    board.state(10 * MS, 123_456)
    command = answer(session, board, 10 * MS, thrust=np.full(8, 7.0), host_cycle=41)[-1]
    assert (command.state_time_us, command.host_cycle) == (123_456, 41)
    assert command.thrust_1 == 0.0                                # not armed: zero thrust
    now = arm(session, board)
    command = answer(session, board, now, thrust=np.full(8, 7.0), host_cycle=70_000)[-1]
    assert command.thrust_1 == 7.0 and command.host_cycle == 70_000 & 0xFFFF


def test_forces_the_wire_cannot_carry_are_limited_or_zeroed_and_counted():
    session, board = connected()
    now = arm(session, board)
    board.state(now + 10 * MS, now + 10 * MS, flags=VALID | StateFlags.ARMED)
    command = answer(session, board, now + 10 * MS, thrust=[500.0, -500.0, 60.0, 0, 0, 0, 0, 0])[-1]
    assert (command.thrust_1, command.thrust_2, command.thrust_3) == (327.67, -327.68, 60.0)   # the board clamps +-40 N
    board.state(now + 20 * MS, now + 20 * MS, flags=VALID | StateFlags.ARMED)
    command = answer(session, board, now + 20 * MS, thrust=[np.nan] + [5.0] * 7)[-1]
    assert command.thrust_2 == 0.0
    assert session.counters.forces_beyond_wire == 2 and session.counters.commands_not_finite == 1


def test_failsafe_stops_commanding_and_the_host_rearms_by_its_policy():
    """HOST-ARM-4: FAILSAFE in STATE stops commanding; re-armed when the checks pass again, at
    most rearm_limit times; past that the session ends with an error."""
    session, board = connected(rearm_limit=1)
    now = arm(session, board)
    board.state(now + 10 * MS, now + 10 * MS, flags=VALID | StateFlags.FAILSAFE)
    assert not session.active and session.arming is Arming.DISARMED and session.counters.failsafes_seen == 1
    now = arm(session, board, start_ms=now // MS + 20)
    assert session.counters.rearms == 1
    board.state(now + 10 * MS, now + 10 * MS, flags=VALID | StateFlags.FAILSAFE)
    assert run_until_arm(session, board, start_ms=now // MS + 20) is None
    assert isinstance(session.error, BoardRefusedError) and "re-arm limit 1" in str(session.error)


def test_status_with_a_board_fault_is_final():
    session, board = connected()
    board.send(make("STATUS", mode=Mode.FAILSAFE, failsafe_reason=FailsafeReason.BOARD_FAULT, obstacle_mask=0,
                    cmds_applied=0, cmds_ignored=0, late_cmds=0, stale_cmds=0, clipped_outputs=0, failsafe_count=1,
                    pose_fixes=0, sensor_rejects=0), 5 * MS)
    assert isinstance(session.error, BoardRefusedError) and "BOARD_FAULT" in str(session.error)


def test_late_states_and_the_state_timeout():
    """HOST-CMD-2: a state older than STATE_LATE_MS on arrival is never controlled from; no
    STATE for STATE_TIMEOUT_MS: link lost, stop commanding, restart the handshake."""
    session, board = connected()                  # its first STATE, board time 0, arrived at host 1 ms
    session.take_state()
    board.state(21 * MS, 20 * MS)                 # the provisional offset (host = board + 1 ms): on time
    assert not session.take_state().late
    board.state(61 * MS, 30 * MS)                 # board time 30 ms arrives at host 61 ms: 30 ms old
    late = session.take_state()
    assert late.late and late.age_us == 30 * MS and session.counters.states_late == 1
    now = arm(session, board, start_ms=70)
    board.heartbeat(now, now // MS)
    session.take_state()
    session.poll(now + 99 * MS)
    assert session.phase is Phase.CONNECTED
    session.poll(now + 100 * MS)
    assert session.phase is Phase.CONNECTING and not session.active
    assert "STATE_TIMEOUT_MS" in session.events[-1].detail
    assert names(board.take(session.idle_output(now + 100 * MS))) == ["HELLO", "HEARTBEAT"]


def test_time_sync_keeps_the_offset_of_the_smallest_round_trip():
    """HOST-TS-1: the sample with the smallest rtt of the last 8, board times converted with
    it, forgotten on a new handshake; in lockstep there is no time sync: board time is host time."""
    board_minus_host = 5_000_000
    session = HostSession(LinkKind.SERIAL, TimeMode.REALTIME)
    board = ScriptedBoard(session)
    board.take(session.start(0))
    board.state(1 * MS, 1 * MS + board_minus_host, flags=StateFlags(0))
    board.hello(1 * MS)
    replies = [(3000, 40), (500, 10), (2000, 25)]   # (round trip, board processing), us
    for k, (rtt, processing) in enumerate(replies):
        now = (100 + 1000 * k) * MS
        board.heartbeat(now, now // MS)
        board.state(now, now + board_minus_host)
        request = next(m for m in answer(session, board, now) if codec_of(m).spec.name == "TIME_SYNC_REQ")
        t2 = request.t1_host_us + board_minus_host + (rtt - processing) // 2
        board.send(make("TIME_SYNC_RESP", t1_host_us=request.t1_host_us, t2_board_rx_us=t2,
                        t3_board_tx_us=t2 + processing), now + rtt)
    assert session.time_sync.best.rtt_us == 500 - 10
    assert session.time_sync.best.offset_us == pytest.approx(board_minus_host, abs=1)
    board.state(now + 10 * MS, now + 10 * MS + board_minus_host - 3000)   # measured 3 ms before it arrived
    assert session.take_state().age_us == pytest.approx(3000, abs=2)
    board.hello(now + 20 * MS)
    assert session.time_sync.count == 0

    lockstep, lboard = connected(TimeMode.LOCKSTEP)
    for k in range(300):
        lboard.state(0, 10 * MS * k)
        lboard.heartbeat(0, 10 * k)
        assert "TIME_SYNC_REQ" not in names(answer(lockstep, lboard, 0))
    assert lockstep.now_us == 2990 * MS


def test_board_reset_by_hello_or_uptime():
    """HOST-RST-1: a board HELLO while connected, or HEARTBEAT uptime going back."""
    session, board = connected()
    board.heartbeat(5 * MS, 10_000)
    board.heartbeat(105 * MS, 10_100)
    assert session.phase is Phase.CONNECTED
    board.heartbeat(205 * MS, 3)
    assert session.phase is Phase.CONNECTING and "uptime went back" in session.events[-1].detail
    board.hello(210 * MS)
    assert session.phase is Phase.CONNECTED
    board.hello(600 * MS)      # not the answer to a HELLO of this attempt (long after)
    assert session.phase is Phase.CONNECTING and "HOST-RST-1" in session.events[-1].detail


def test_the_answer_to_a_hello_retry_is_not_a_reset_an_announce_is():
    """Realtime: a board HELLO right after a STATE answers one of this attempt's HELLOs; one
    without a STATE (the announce of a board that is not handshaken) is a reset, even soon
    after the handshake."""
    session = HostSession(LinkKind.SERIAL, TimeMode.REALTIME)
    board = ScriptedBoard(session)
    board.take(session.start(0))
    board.take(session.idle_output(200 * MS))   # the retry
    board.hello(201 * MS)                       # the board's announce, or the answer to the first
    board.state(203 * MS, 10 * MS, flags=StateFlags(0))
    board.hello(203 * MS)                       # the answer to the retry, in the STATE's cycle
    assert session.phase is Phase.CONNECTED and session.counters.late_hello_replies == 1
    session.take_state()
    board.hello(250 * MS)                       # no STATE with it: the board reset
    assert session.phase is Phase.CONNECTING and session.counters.restarts == 1


def test_lockstep_hello_retries_run_on_board_time_once_the_board_talks():
    """Lockstep: the HELLO accepted is the board's one answer, so any other board HELLO is a
    reset (nothing is waited for that cannot come); a HELLO whose answer was lost on the line
    is repeated after HELLO_RETRY_MS of board time (the STATEs go on), deterministically."""
    session = HostSession(LinkKind.SERIAL, TimeMode.LOCKSTEP)
    board = ScriptedBoard(session)
    board.take(session.start(0))
    assert not session.heard_since_hello
    retries = []
    for k in range(25):                          # the board handshook; its HELLO answer was lost
        board.state(0, 1_000_000 + 10 * MS * k, flags=StateFlags(0))
        assert session.heard_since_hello
        if "HELLO" in names(board.take(session.idle_output(0))):
            retries.append(session.now_us)
    assert retries == [200 * MS]                 # one retry, after 200 ms of board time
    board.state(0, 1_250_000, flags=StateFlags(0))
    board.hello(0)
    assert session.phase is Phase.CONNECTED
    board.state(0, 1_260_000, flags=StateFlags(0))
    board.hello(0)                               # not owed: a reset
    assert session.phase is Phase.CONNECTING and session.counters.restarts == 1


def test_one_slot_frame_per_cycle_in_priority_order():
    """HOST-SCHED-1: ACK > ARM > HELLO > TIME_SYNC_REQ > HEARTBEAT, at most one per command."""
    session, board = connected(auto_arm=False)
    for k in range(100):                                     # heartbeats and a first time sync
        now = (1 + 10 * k) * MS
        board.state(now, now)
        board.heartbeat(now, now // MS)
        answer(session, board, now, host_cycle=k + 1)
    session.request_arm()                                    # ARM, TIME_SYNC_REQ, HEARTBEAT due now,
    board.send(make("ARM", action=1), now)                   # and an ACK UNSUPPORTED to this
    slots = []
    for k in range(5):
        now += 10 * MS
        board.state(now, now)
        sent = names(answer(session, board, now, host_cycle=200 + k))
        assert sent[-1] == "THRUSTER_CMD" and len(sent) <= 2
        slots.append(sent[0] if len(sent) == 2 else None)
    assert slots == ["ACK", "ARM", "TIME_SYNC_REQ", "HEARTBEAT", None]


def test_host_only_messages_from_the_board_side_are_answered_unsupported():
    """HOST-LINK-1: ACK UNSUPPORTED with the message's id and sequence number; an ACK is never
    answered."""
    session, board = connected(auto_arm=False)
    board.send(make("TIME_SYNC_REQ", t1_host_us=5), 2 * MS)
    board.send(make("ACK", request_id=0x11, request_seq=3, code=AckCode.UNSUPPORTED), 3 * MS)
    board.state(10 * MS, 10 * MS)
    sent = answer(session, board, 10 * MS)
    assert names(sent) == ["ACK", "THRUSTER_CMD"]
    assert (sent[0].request_id, sent[0].code) == (spec.BY_NAME["TIME_SYNC_REQ"].id, AckCode.UNSUPPORTED)
    assert session.counters.board_nacks == 1
    board.state(20 * MS, 20 * MS)
    assert "ACK" not in names(answer(session, board, 20 * MS))


def test_the_idle_line_time_is_configurable_for_usb_adapters():
    """HOST-LINK-2: an adapter that delivers a frame in two pieces 16 ms apart."""
    frame = make_port(LinkKind.SERIAL, spec.BOARD).encode(hello(Role.BOARD, (2, 0, 0)))[0]
    for idle_us, connects in ((spec.LIMIT["IDLE_FLUSH_US"], False), (20 * MS, True)):
        session = HostSession(LinkKind.SERIAL, TimeMode.REALTIME, idle_flush_us=idle_us)
        session.start(0)
        session.feed(frame[:10], 1 * MS)
        session.feed(frame[10:], 17 * MS)
        assert (session.phase is Phase.CONNECTED) is connects


def test_lockstep_answers_every_state_it_decoded():
    """The lockstep contract: the states the loop never saw (before the handshake, overtaken,
    dropped by a restart) are answered too, with zero thrust."""
    session = HostSession(LinkKind.SERIAL, TimeMode.LOCKSTEP)
    board = ScriptedBoard(session)
    board.take(session.start(0))
    board.state(0, 1000, flags=StateFlags(0))       # before the handshake: answered at once
    assert [m.state_time_us for m in board.take(session.idle_output(0)) if codec_of(m).spec.name == "THRUSTER_CMD"] \
        == [1000]
    board.state(0, 11_000, flags=StateFlags(0))     # the board's HELLO answer comes after it
    board.hello(0)
    board.state(0, 21_000)                          # overtaken before the loop takes one
    board.state(0, 31_000)
    sent = answer(session, board, 0)
    commands = [m.state_time_us for m in sent if codec_of(m).spec.name == "THRUSTER_CMD"]
    assert sorted(commands) == [11_000, 21_000, 31_000]
    assert session.counters.commands_owed == 3 and session.counters.commands_sent == 4


def test_state_times_never_go_back_when_time_sync_corrects_the_provisional_offset():
    """The first STATE sat 12 ms in a buffer: the provisional offset dated it 12 ms late; the
    first TIME_SYNC reply corrects the dating by at most SLEW_US a state, so host time keeps
    growing (by at least a cycle less the slew) and reaches the true times."""
    session = HostSession(LinkKind.SERIAL, TimeMode.REALTIME)
    board = ScriptedBoard(session)
    board.take(session.start(0))
    board.state(13 * MS, 1 * MS, flags=StateFlags(0))     # measured at host 1 ms, read at 13 ms
    board.hello(13 * MS)
    times = [session.take_state().time_us]
    assert times[0] == 13 * MS                            # provisional: taken as on time
    board.heartbeat(20 * MS, 20)
    board.state(23 * MS, 11 * MS)
    request = next(m for m in answer(session, board, 23 * MS) if codec_of(m).spec.name == "TIME_SYNC_REQ")
    times.append(23 * MS)
    board.send(make("TIME_SYNC_RESP", t1_host_us=request.t1_host_us, t2_board_rx_us=request.t1_host_us,
                    t3_board_tx_us=request.t1_host_us), 23 * MS)   # board clock = host clock, zero rtt
    for k in range(2, 20):
        board.state((10 * k + 1) * MS + 500, (10 * k + 1) * MS)
        times.append(session.take_state().time_us)
    steps = np.diff(times)
    assert np.all(steps >= 10 * MS - SLEW_US) and np.all(steps <= 10 * MS)
    assert times[-1] == 191 * MS                          # the true time once the slew is done


def test_the_rearm_limit_counts_within_a_minute():
    """A rare failsafe in a long run does not use the limit up: it counts re-arms per minute."""
    session, board = connected(rearm_limit=1)
    now = arm(session, board)
    for k in range(3):                                  # a failsafe every 70 s, re-armed each time
        start = now + 70_000 * MS
        board.heartbeat(start, start // MS)
        board.state(start, start, flags=VALID | StateFlags.FAILSAFE)
        now = arm(session, board, start_ms=start // MS + 10)
    assert session.counters.rearms == 3 and session.error is None


def test_lockstep_a_frame_split_after_a_state_is_not_cut_by_the_idle_line_rule():
    """Lockstep time is board time: the bytes that bring a STATE arrived at its time, so a frame
    begun behind the STATE in the same read and finished in the next read (a board writing frame
    by frame or byte by byte: the C board, QEMU's USART) is whole, however long the host took in
    between (stamped with the time before that STATE, it was cut at the next read)."""
    session, board = connected(mode=TimeMode.LOCKSTEP, auto_arm=False)
    board.state(0, 1_000_000)
    answer(session, board, 0)
    state = board.port.encode(make("STATE", board_time_us=1_010_000, cmd_cycle=0, flags=int(VALID), x=0.0, y=0.0,
                                   z=0.0, phi=0.0, theta=0.0, psi=0.0, u=0.0, v=0.0, w=0.0, p=0.0, q=0.0, r=0.0))[0]
    heartbeat = board.port.encode(make("HEARTBEAT", uptime_ms=1010, mode=Mode.DISARMED))[0]
    before = session.port.counters().messages_rx
    session.feed(state + heartbeat[:5], 0)            # STATE 10 ms on, half a HEARTBEAT behind it
    session.feed(heartbeat[5:], 0)
    counters = session.port.counters()
    assert session.now_us == 1_010_000 and counters.truncated == 0 and counters.messages_rx == before + 2


def test_in_realtime_the_idle_line_counts_only_while_the_host_listens():
    """LINK-SER-3 drops a frame left unfinished for IDLE_FLUSH_US of idle line. A board that writes
    a frame byte by byte (QEMU's USART, a USB-serial adapter's packets) leaves the host half a
    frame whenever a read lands inside one; the host then computes, and the rest waits in the
    kernel meanwhile: the line was not idle. The link says when each read ends and the next
    begins (`not_listening`, `listening`), and only the time in reads counts: the frame is whole
    after a long computation, and cut when the host has listened for the idle time in all, in one
    read or over several."""
    idle = spec.LIMIT["IDLE_FLUSH_US"]
    frame = None

    def fragment_then_rest(reads):
        """The first 7 bytes at 10 ms, then reads of (listened, then deaf) microseconds, then the rest."""
        nonlocal frame
        session, board = connected()
        frame = board.port.encode(make("HEARTBEAT", uptime_ms=5, mode=Mode.DISARMED))[0]
        received = session.counters_snapshot()["link"]["messages_rx"]
        t = 10 * MS
        session.listening(t)
        session.feed(frame[:7], t, 0)
        for listened, deaf in reads:
            t += listened
            session.poll(t)
            session.not_listening(t)
            t += deaf
            session.listening(t)
        session.feed(frame[7:], t, 0)
        link = session.counters_snapshot()["link"]
        return link["truncated"], link["messages_rx"] - received

    assert fragment_then_rest([(0, idle + 500)]) == (0, 1)                  # computed past the idle time
    assert fragment_then_rest([(idle // 2, idle), (idle // 3, idle)]) == (0, 1)   # listened 5/6 of it
    assert fragment_then_rest([(idle * 3 // 4, idle), (idle * 3 // 4, 0)]) == (1, 0)  # 3/2 of it, in two reads
    session, board = connected()
    session.not_listening(20 * MS)   # without the link's marks (a caller that never computes) ...
    session.listening(20 * MS)
    session.feed(frame[:7], 20 * MS, 0)
    session.feed(frame[7:], 20 * MS + idle, 0)   # ... a gap of the idle time cuts the frame
    assert session.counters_snapshot()["link"]["truncated"] == 1
