"""The interface board's firmware: docs/PROTOCOL.md section 5, over the HAL (firmware_stub/hal.py).

    fw = Firmware(hal)          # loads and checks the config store, drives the outputs neutral
    while True:
        fw.tick(hal.micros())   # at every 10 ms cycle boundary and whenever input arrives

One tick, in this order: read the sensors (bounded), read and handle the host link (bounded),
run the watchdogs, and, when a cycle boundary has passed, send STATE and at most one slot frame.
Everything is driven by the time passed in (u32 microseconds, wrapping arithmetic of
protocol.clock); the firmware reads no clock but the HAL's at the moment a TIME_SYNC_RESP is
handed to the link (its t3). No heap growth after construction beyond Python's own objects: the
queues have fixed depths, so the C port keeps fixed buffers (docs/FIRMWARE.md).

Requirement ids (BOARD-xxx-n) refer to docs/PROTOCOL.md, where each rule is written down.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections import deque
from dataclasses import dataclass

from firmware_stub.config import FIRMWARE_VERSION, PWM_RANGE_US, BoardConfig, EstimatorConfig, config_errors
from firmware_stub.estimator import Estimate, Estimator
from firmware_stub.hal import Hal, PositioningSource
from firmware_stub.link import HostLink
from firmware_stub.positioning import HalSamples
from firmware_stub.sensors import ImuSample, ObstacleFix, PoseFix
from firmware_stub.thrust import ThrustMap
from protocol import spec
from protocol.clock import diff_u32, is_newer_u16
from protocol.codec import CODECS_BY_NAME, FieldRangeError, make, to_raw
from protocol.framing import Received
from protocol.handshake import hello, incompatibility
from protocol.port import LinkCounters, LinkKind
from protocol.sequence import SeqEvent
from protocol.spec import AckCode, ArmAction, FailsafeReason, Mode, ObstacleShape, StateFlags

U32 = 0xFFFF_FFFF
U16 = 0xFFFF
CYCLE_US = spec.CYCLE_MS * 1000
_US = {name: value * 1000 for name, value in spec.LIMIT.items() if name.endswith("_MS")}
NEUTRAL_FALLBACK_US = 1500
"""Output pulse when the stored neutral pulse itself is unusable (the servo convention)."""
ACK_QUEUE_DEPTH = 4
"""ACKs waiting for a slot; a fifth replaces the oldest (counted acks_dropped)."""
SENSOR_READS_PER_TICK = 16
"""Samples of each sensor taken per tick at most: bounded work, the rest waits in the HAL."""

_ID = {m.name: m.id for m in spec.MESSAGES}
_OBSTACLE_FIELDS = {f.name: f for f in spec.BY_NAME["OBSTACLE"].fields}
_STATE_FIELDS = spec.BY_NAME["STATE"].fields[3:]  # x .. r, the scaled fields


def next_cycle(due_us: int, now_us: int) -> tuple[int, int]:
    """A cycle run at board time `now_us` for the boundary due at `due_us`: the next boundary and
    how many the cycle skipped. More than a whole cycle late, the missed boundaries are skipped
    and the grid restarts at `now_us` (BOARD-CLK-2; fw.c's cycle() is the same rule)."""
    next_us = (due_us + CYCLE_US) & U32
    late_us = diff_u32(now_us, next_us)
    if late_us >= 0:
        return (now_us + CYCLE_US) & U32, late_us // CYCLE_US + 1
    return next_us, 0


class Handshake(enum.Enum):
    NONE = "none"  # no HELLO yet, or the host's heartbeat timed out
    OK = "ok"  # a compatible host HELLO
    INCOMPATIBLE = "incompatible"  # the last host HELLO was incompatible


@dataclass
class FirmwareCounters:
    """Everything the firmware counts (the wire carries the first eight in STATUS)."""

    cmds_applied: int = 0
    cmds_ignored: int = 0  # THRUSTER_CMD while not ARMED or not handshaken (BOARD-CMD-1)
    late_cmds: int = 0
    stale_cmds: int = 0
    clipped_outputs: int = 0  # one per force beyond its limit
    failsafe_count: int = 0
    pose_fixes: int = 0
    sensor_rejects: int = 0
    imu_samples: int = 0
    obstacle_fixes: int = 0
    tx_dropped: int = 0  # messages the transmit buffer could not take (LINK_STATUS)
    acks_dropped: int = 0  # ACKs pushed out of the queue before a slot was free
    host_nacks: int = 0  # ACKs from the host with a refusal code (it does not support a message)
    foreign_hellos: int = 0  # HELLOs with a role other than HOST (an echo, another board): not answered
    cycles_skipped: int = 0  # cycle boundaries missed because tick came late


@dataclass(frozen=True)
class AppliedCommand:
    """The command whose outputs are in effect (introspection for the emulator's monitors)."""

    host_cycle: int
    state_time_us: int
    applied_us: int
    age_us: int
    requested_cn: tuple[int, ...]  # the forces as received, centinewtons
    forces_cn: tuple[int, ...]  # after the clamp
    pulses_us: tuple[int, ...]
    late: bool
    clipped: int  # forces clipped in this command


@dataclass
class _Timer:
    """A periodic due time on the wrapping clock. A late send keeps the phase; more than a
    period late restarts it from now."""

    period_us: int
    next_us: int

    def due(self, now_us: int) -> bool:
        return diff_u32(now_us, self.next_us) >= 0

    def consume(self, now_us: int) -> None:
        self.next_us = (self.next_us + self.period_us) & U32
        if diff_u32(now_us, self.next_us) >= 0:
            self.next_us = (now_us + self.period_us) & U32


@dataclass
class _ObstacleSlot:
    fix: ObstacleFix | None = None  # the newest accepted fix (None: slot free)
    empty_due_us: int | None = None  # the slot became free at this time; announce it once


class Firmware:
    def __init__(self, hal: Hal, positioning: PositioningSource | None = None) -> None:
        """Loads and checks the config store and drives every output to the neutral pulse.
        A config that fails its checks leaves the board in FAILSAFE(BOARD_FAULT) (BOARD-FLT-1)."""
        self._hal = hal
        self._positioning = positioning if positioning is not None else HalSamples(hal)
        config = hal.config_load()
        self.config: BoardConfig = config
        self.config_errors: tuple[str, ...] = tuple(config_errors(config))
        fault = bool(self.config_errors)
        neutral = config.pwm_neutral_us
        if not isinstance(neutral, int) or not PWM_RANGE_US[0] <= neutral <= PWM_RANGE_US[1]:
            neutral = NEUTRAL_FALLBACK_US
        self._neutral = (neutral,) * spec.N_THRUSTERS
        self.link_kind = config.link if isinstance(config.link, LinkKind) else LinkKind.SERIAL
        self._link = HostLink(hal, self.link_kind)
        self._thrust = None if fault else ThrustMap(config.t200_table, neutral, config.thrust_limit_forward_n,
                                                     config.thrust_limit_reverse_n)
        self._estimator = Estimator(EstimatorConfig() if fault else config.estimator)
        version = config.software_version
        version_ok = len(version) == 3 and all(isinstance(v, int) and 0 <= v <= 255 for v in version)
        self._sw_version = tuple(version) if version_ok else FIRMWARE_VERSION
        self.counters = FirmwareCounters()
        self.mode = Mode.DISARMED
        self.failsafe_reason = FailsafeReason.NONE
        if fault:
            self.mode, self.failsafe_reason = Mode.FAILSAFE, FailsafeReason.BOARD_FAULT
            self.counters.failsafe_count = 1
        self.handshake = Handshake.NONE
        self.peer_problem: str | None = None  # why the last host HELLO was incompatible
        self.pwm_us: tuple[int, ...] = self._neutral
        hal.pwm_write(self.pwm_us)
        self.last_command: AppliedCommand | None = None  # whose outputs are in effect (None: neutral)
        self.cmd_cycle = 0  # host_cycle of the last command applied since boot (STATE.cmd_cycle)
        self.estimate = Estimate(0, False)
        self.flags = StateFlags(0)
        self.uptime_ms = 0
        self._obstacles = [_ObstacleSlot() for _ in range(spec.MAX_OBSTACLES)]
        self._acks: deque[tuple[int, int, AckCode]] = deque()
        self._time_sync: tuple[int, int] | None = None  # (t1 of the request, t2 = its arrival)
        self._hello_reply_due = False
        self._status_due = False
        self._last_arm: tuple[int, AckCode] | None = None  # (seq, answer) of the last ARM executed
        self._last_cycle: int | None = None  # host_cycle applied last in this arming (BOARD-CMD-2)
        self._stale_run = 0
        self._host_heartbeat_us = 0
        self._host_heartbeat_seen = False
        self._last_cmd_us = 0
        self._rr_slot = 0
        self._booted = False
        self._last_tick_us = 0
        self._uptime_rem_us = 0
        self._next_cycle_us = 0
        self._timers: dict[str, _Timer] = {}

    # ---------------------------------------------------------------- the main loop

    def tick(self, now_us: int) -> None:
        """Run everything that is due at board time `now_us` (a u32 reading of the HAL clock,
        non-decreasing modulo 2^32). Call at every cycle boundary and whenever input arrives."""
        if not _is_u32(now_us):
            raise ValueError(f"now_us must be a u32 microsecond time, got {now_us!r}")
        if not self._booted:
            self._boot(now_us)
        self._advance_uptime(now_us)
        self._read_sensors(now_us)
        for received in self._link.receive(now_us):
            self._dispatch(received, now_us)
        self._watchdogs(now_us)
        if diff_u32(now_us, self._next_cycle_us) >= 0:
            self._cycle(now_us)

    def _boot(self, now_us: int) -> None:
        self._booted = True
        self._last_tick_us = now_us
        self._next_cycle_us = now_us

        def timer(limit: str, phase_ms: int) -> _Timer:
            # Distinct phases, so the periodic slot messages rarely want the same cycle.
            return _Timer(_US[limit], (now_us + phase_ms * 1000) & U32)

        self._timers = {
            "HELLO": timer("HELLO_RETRY_MS", 0),
            "HEARTBEAT": timer("HEARTBEAT_PERIOD_MS", 0),
            "PWM_OUTPUT": timer("PWM_OUTPUT_PERIOD_MS", 50),
            "STATUS": timer("STATUS_PERIOD_MS", 0),
            "LINK_STATUS": timer("STATUS_PERIOD_MS", 500),
        }

    def _advance_uptime(self, now_us: int) -> None:
        elapsed = diff_u32(now_us, self._last_tick_us)
        if elapsed > 0:
            total = self._uptime_rem_us + elapsed
            self.uptime_ms += total // 1000
            self._uptime_rem_us = total % 1000
            self._last_tick_us = now_us

    # ---------------------------------------------------------------- sensors

    def _read_sensors(self, now_us: int) -> None:
        for _ in range(SENSOR_READS_PER_TICK):
            sample = self._hal.imu_read()
            if sample is None:
                break
            ok = _finite(sample) and self._estimator.imu(sample, now_us)
            self._count_sensor(ok, "imu_samples")
        self.counters.sensor_rejects += self._positioning.poll(now_us)
        for _ in range(SENSOR_READS_PER_TICK):
            fix = self._positioning.pose_read()
            if fix is None:
                break
            ok = _finite(fix) and self._estimator.pose(fix, now_us)
            self._count_sensor(ok, "pose_fixes")
        for _ in range(SENSOR_READS_PER_TICK):
            obstacle = self._positioning.obstacle_read()
            if obstacle is None:
                break
            self._count_sensor(self._take_obstacle(obstacle, now_us), "obstacle_fixes")

    def _count_sensor(self, accepted: bool, counter: str) -> None:
        if accepted:
            setattr(self.counters, counter, getattr(self.counters, counter) + 1)
        else:
            self.counters.sensor_rejects += 1

    def _take_obstacle(self, fix: ObstacleFix, now_us: int) -> bool:
        """BOARD-OBS-1..3: relay the newest fix of each slot; refuse what cannot be relayed."""
        if not (_is_u32(fix.meas_time_us) and isinstance(fix.slot, int) and 0 <= fix.slot < spec.MAX_OBSTACLES
                and fix.shape in set(ObstacleShape)) or diff_u32(now_us, fix.meas_time_us) < 0:
            return False
        slot = self._obstacles[fix.slot]
        previous = slot.fix
        if (previous is not None and 0 <= diff_u32(now_us, previous.meas_time_us) <= _US["OBSTACLE_STALE_MS"]
                and diff_u32(fix.meas_time_us, previous.meas_time_us) <= 0):
            return False  # not newer than the fix held (reordered or repeated)
        if fix.shape == ObstacleShape.EMPTY:  # the other values are ignored
            if previous is not None:
                slot.fix, slot.empty_due_us = None, fix.meas_time_us
            return True
        shaped = all(isinstance(v, tuple) and len(v) == 3
                     for v in (fix.semi_axes_m, fix.exponents, fix.center_m, fix.velocity_mps))
        if not (shaped and _finite(fix) and _representable(fix)):
            return False
        slot.fix, slot.empty_due_us = fix, None
        return True

    # ---------------------------------------------------------------- host link

    def _dispatch(self, received: Received, now_us: int) -> None:
        message = received.message
        handler = {
            _ID["HELLO"]: self._on_hello,
            _ID["HEARTBEAT"]: self._on_heartbeat,
            _ID["TIME_SYNC_REQ"]: self._on_time_sync,
            _ID["ARM"]: self._on_arm,
            _ID["THRUSTER_CMD"]: self._on_command,
            _ID["ACK"]: self._on_ack,
        }.get(message.ID)
        if handler is None:  # a message the host does not send (BOARD-LINK-3)
            self._queue_ack(message.ID, received.seq, AckCode.UNSUPPORTED)
        else:
            handler(received, now_us)

    def _on_hello(self, received: Received, now_us: int) -> None:
        message = received.message
        if message.role != spec.Role.HOST:
            self.counters.foreign_hellos += 1  # BOARD-HS-6: never answered (an echo would loop)
            return
        problem = incompatibility(message, received.version, spec.Role.BOARD)
        # BOARD-HS-4: every host HELLO starts a new session.
        self._link.port.reset_rx_sequence()
        self._last_cycle = None
        self._stale_run = 0
        self._last_arm = None
        if self.mode == Mode.ARMED:
            self._enter_failsafe(FailsafeReason.NEW_HANDSHAKE)  # BOARD-HS-5
        self.handshake = Handshake.OK if problem is None else Handshake.INCOMPATIBLE
        self.peer_problem = problem
        self._host_heartbeat_us, self._host_heartbeat_seen = now_us, False
        self._hello_reply_due = True
        self._status_due = problem is None

    def _on_heartbeat(self, received: Received, now_us: int) -> None:
        if self.handshake is Handshake.OK:
            self._host_heartbeat_us, self._host_heartbeat_seen = now_us, True

    def _on_time_sync(self, received: Received, now_us: int) -> None:
        self._time_sync = (received.message.t1_host_us, now_us)  # a newer request replaces an unanswered one

    def _on_ack(self, received: Received, now_us: int) -> None:
        if received.message.code != AckCode.ACCEPTED:
            self.counters.host_nacks += 1  # BOARD-LINK-4: an ACK is never answered

    def _on_arm(self, received: Received, now_us: int) -> None:
        seq, event = received.seq, received.seq_event
        if event is SeqEvent.DUPLICATE:  # BOARD-ARM-9: answer again, do not execute again
            if self._last_arm is not None and self._last_arm[0] == seq:
                self._queue_ack(_ID["ARM"], seq, self._last_arm[1])
            return
        if event is SeqEvent.REORDERED:  # BOARD-ARM-10: an older ARM must not undo a newer one
            return
        code = self._arm(received.message.action, now_us)
        self._last_arm = (seq, code)
        self._queue_ack(_ID["ARM"], seq, code)

    def _arm(self, action: int, now_us: int) -> AckCode:
        """BOARD-ARM-1..8, in this order."""
        if action not in (ArmAction.DISARM, ArmAction.ARM):
            return AckCode.BAD_VALUE
        if self.failsafe_reason == FailsafeReason.BOARD_FAULT:
            return AckCode.FAILSAFE_ACTIVE
        if action == ArmAction.DISARM:
            if self.mode != Mode.DISARMED:
                self._set_mode(Mode.DISARMED, FailsafeReason.NONE)
            return AckCode.ACCEPTED
        if self.handshake is not Handshake.OK:
            return AckCode.INCOMPATIBLE if self.handshake is Handshake.INCOMPATIBLE else AckCode.NOT_HANDSHAKEN
        if not self._heartbeat_fresh(now_us):
            return AckCode.NO_HEARTBEAT
        if not self._estimator.valid(now_us):
            return AckCode.STATE_INVALID
        if self.mode != Mode.ARMED:
            # Every other failsafe trigger has cleared once the checks above pass (BOARD-ARM-7).
            self._set_mode(Mode.ARMED, FailsafeReason.NONE)
            self._last_cycle = None
            self._stale_run = 0
            self._last_cmd_us = now_us  # CMD_TIMEOUT runs from the arming
        return AckCode.ACCEPTED

    def _on_command(self, received: Received, now_us: int) -> None:
        """BOARD-CMD-1..8."""
        if self.handshake is not Handshake.OK or self.mode != Mode.ARMED:
            self.counters.cmds_ignored += 1
            return
        if received.seq_event in (SeqEvent.DUPLICATE, SeqEvent.REORDERED):
            return  # counted by the sequence tracker; an old command never overwrites a newer one
        state_time_us, host_cycle, *requested = CODECS_BY_NAME["THRUSTER_CMD"].raw_values(received.message)
        age_us = diff_u32(now_us, state_time_us)
        fresh = self._last_cycle is None or is_newer_u16(host_cycle, self._last_cycle)
        if not fresh or not 0 <= age_us <= _US["CMD_STALE_MS"]:
            self.counters.stale_cmds += 1
            self._stale_run += 1
            if self._stale_run >= spec.LIMIT["STALE_CMDS_FAILSAFE"]:
                self._enter_failsafe(FailsafeReason.STALE_CMDS)
            return
        late = age_us > _US["CMD_LATE_MS"]
        clamped = [self._thrust.clamp(force) for force in requested]
        clipped = sum(was_clipped for _, was_clipped in clamped)
        forces = tuple(force for force, _ in clamped)
        pulses = tuple(self._thrust.pulse_us(force) for force in forces)
        self.counters.cmds_applied += 1
        self.counters.late_cmds += late
        self.counters.clipped_outputs += clipped
        self._stale_run = 0
        self._last_cycle = self.cmd_cycle = host_cycle
        self._last_cmd_us = now_us
        self.last_command = AppliedCommand(host_cycle, state_time_us, now_us, age_us, tuple(requested), forces,
                                           pulses, late, clipped)
        self._write_pwm(pulses)

    def _heartbeat_fresh(self, now_us: int) -> bool:
        return self._host_heartbeat_seen and diff_u32(now_us, self._host_heartbeat_us) < _US["HEARTBEAT_TIMEOUT_MS"]

    # ---------------------------------------------------------------- watchdogs and modes

    def _watchdogs(self, now_us: int) -> None:
        """BOARD-WD-1..4, in this order; the first trigger is the latched reason."""
        if self.handshake is Handshake.OK and diff_u32(now_us, self._host_heartbeat_us) >= _US["HEARTBEAT_TIMEOUT_MS"]:
            self.handshake = Handshake.NONE
            if self.mode == Mode.ARMED:
                self._enter_failsafe(FailsafeReason.HEARTBEAT_TIMEOUT)
        if self.mode == Mode.ARMED and diff_u32(now_us, self._last_cmd_us) >= _US["CMD_TIMEOUT_MS"]:
            self._enter_failsafe(FailsafeReason.CMD_TIMEOUT)
        if self.mode == Mode.ARMED and not self._estimator.valid(now_us):
            self._enter_failsafe(FailsafeReason.STATE_INVALID)

    def _enter_failsafe(self, reason: FailsafeReason) -> None:
        self.counters.failsafe_count += 1
        self._set_mode(Mode.FAILSAFE, reason)

    def _set_mode(self, mode: Mode, reason: FailsafeReason) -> None:
        """Every mode change drives the outputs neutral (a command re-applies them in ARMED)
        and sends a STATUS in the next slot."""
        self.mode, self.failsafe_reason = mode, reason
        self.last_command = None
        self._write_pwm(self._neutral)
        self._status_due = True

    def _write_pwm(self, pulses: tuple[int, ...]) -> None:
        if pulses != self.pwm_us:
            self.pwm_us = pulses
            self._hal.pwm_write(pulses)

    # ---------------------------------------------------------------- the cycle

    def _cycle(self, now_us: int) -> None:
        self._next_cycle_us, skipped = next_cycle(self._next_cycle_us, now_us)
        self.counters.cycles_skipped += skipped
        self.estimate = self._estimator.estimate(now_us)
        if self.handshake is Handshake.OK:  # BOARD-HS-1: nothing but HELLO and replies before
            self._send(self._state_message(now_us))
        self._send_slot(now_us)

    def _state_message(self, now_us: int):
        e = self.estimate
        values, saturated, finite = {}, False, True
        for f in _STATE_FIELDS:
            lo, hi = f.value_range
            value = getattr(e, f.name)
            if not math.isfinite(value):  # never from checked inputs; never a crash either
                value, finite = 0.0, False
            values[f.name] = min(max(value, lo), hi)
            saturated |= not lo <= value <= hi or not finite
        flags = StateFlags(0)
        flags |= StateFlags.ARMED if self.mode == Mode.ARMED else 0
        flags |= StateFlags.FAILSAFE if self.mode == Mode.FAILSAFE else 0
        flags |= StateFlags.STATE_VALID if e.valid and finite else 0
        flags |= StateFlags.RANGE_SATURATED if saturated else 0
        if self.last_command is not None:  # BOARD-CMD-9: they describe the outputs in effect
            flags |= StateFlags.CMD_LATE if self.last_command.late else 0
            flags |= StateFlags.OUTPUT_CLIPPED if self.last_command.clipped else 0
        self.flags = flags
        return make("STATE", board_time_us=now_us, cmd_cycle=self.cmd_cycle, flags=int(flags), **values)

    def _send_slot(self, now_us: int) -> None:
        """BOARD-SCHED-1: the first due message of spec.SLOT_PRIORITY, one per cycle."""
        for name in spec.SLOT_PRIORITY[spec.BOARD]:
            message = self._slot_builders[name](self, now_us)
            if message is not None:
                self._send(message)
                return

    def _send(self, message) -> None:
        if not self._link.send(message):
            self.counters.tx_dropped += 1

    def _queue_ack(self, request_id: int, request_seq: int, code: AckCode) -> None:
        if len(self._acks) == ACK_QUEUE_DEPTH:
            self._acks.popleft()
            self.counters.acks_dropped += 1
        self._acks.append((request_id, request_seq, code))

    def _ack(self, now_us: int):
        if not self._acks:
            return None
        request_id, request_seq, code = self._acks.popleft()
        return make("ACK", request_id=request_id, request_seq=request_seq, code=code)

    def _time_sync_resp(self, now_us: int):
        if self._time_sync is None:
            return None
        t1, t2 = self._time_sync
        self._time_sync = None
        return make("TIME_SYNC_RESP", t1_host_us=t1, t2_board_rx_us=t2, t3_board_tx_us=self._hal.micros() & U32)

    def _hello(self, now_us: int):
        announce = self.handshake is not Handshake.OK and self._timers["HELLO"].due(now_us)
        if not (self._hello_reply_due or announce):
            return None
        self._hello_reply_due = False
        if announce:
            self._timers["HELLO"].consume(now_us)
        return hello(spec.Role.BOARD, self._sw_version)

    def _periodic(self, name: str, now_us: int) -> bool:
        """Due and allowed: the periodic slot messages wait for the handshake (BOARD-HS-1)."""
        timer = self._timers[name]
        if self.handshake is not Handshake.OK or not timer.due(now_us):
            return False
        timer.consume(now_us)
        return True

    def _status(self, now_us: int):
        if self.handshake is not Handshake.OK:
            return None
        due = self._timers["STATUS"].due(now_us)
        if not (self._status_due or due):
            return None
        if due:
            self._timers["STATUS"].consume(now_us)
        self._status_due = False
        c = self.counters
        return make("STATUS", mode=self.mode, failsafe_reason=self.failsafe_reason, obstacle_mask=self.obstacle_mask,
                    cmds_applied=c.cmds_applied & U16, cmds_ignored=c.cmds_ignored & U16, late_cmds=c.late_cmds & U16,
                    stale_cmds=c.stale_cmds & U16, clipped_outputs=c.clipped_outputs & U16,
                    failsafe_count=c.failsafe_count & U16, pose_fixes=c.pose_fixes & U16,
                    sensor_rejects=c.sensor_rejects & U16)

    def _link_status(self, now_us: int):
        if not self._periodic("LINK_STATUS", now_us):
            return None
        counters = dataclasses.asdict(self.link_counters())
        counters["messages_tx"] += 1  # this message itself (BOARD-STATUS-2)
        return make("LINK_STATUS", tx_dropped=self.counters.tx_dropped & U16,
                    **{name: value & U16 for name, value in counters.items()})

    def _heartbeat(self, now_us: int):
        if not self._periodic("HEARTBEAT", now_us):
            return None
        return make("HEARTBEAT", uptime_ms=self.uptime_ms & U32, mode=self.mode)

    def _pwm_output(self, now_us: int):
        if not self._periodic("PWM_OUTPUT", now_us):
            return None
        return make("PWM_OUTPUT", board_time_us=now_us,
                    **{f"pwm_{k + 1}": pulse for k, pulse in enumerate(self.pwm_us)})

    def _obstacle(self, now_us: int):
        """BOARD-OBS-4: round-robin over the active slots and the slots to announce free."""
        if self.handshake is not Handshake.OK:
            return None
        for k in range(spec.MAX_OBSTACLES):
            index = (self._rr_slot + k) % spec.MAX_OBSTACLES
            slot = self._obstacles[index]
            if slot.fix is None and slot.empty_due_us is None:
                continue
            self._rr_slot = (index + 1) % spec.MAX_OBSTACLES
            if slot.fix is None:
                meas_time_us, slot.empty_due_us = slot.empty_due_us, None
                return make("OBSTACLE", meas_time_us=meas_time_us, slot=index, shape=ObstacleShape.EMPTY,
                            semi_a=0.0, semi_b=0.0, semi_c=0.0, exp_p=0.0, exp_q=0.0, exp_r=0.0,
                            x=0.0, y=0.0, z=0.0, vx=0.0, vy=0.0, vz=0.0)
            return make("OBSTACLE", slot=index, **_obstacle_fields(slot.fix))
        return None

    _slot_builders = {
        "ACK": _ack,
        "TIME_SYNC_RESP": _time_sync_resp,
        "HELLO": _hello,
        "STATUS": _status,
        "LINK_STATUS": _link_status,
        "HEARTBEAT": _heartbeat,
        "PWM_OUTPUT": _pwm_output,
        "OBSTACLE": _obstacle,
    }

    # ---------------------------------------------------------------- introspection

    @property
    def booted(self) -> bool:
        """Whether the first tick has booted it (its cycle's grid starts there)."""
        return self._booted

    @property
    def next_cycle_us(self) -> int:
        """Board time of the next cycle boundary: a realtime main loop sleeps until it or until
        input arrives (as the C board loop waits on fw.next_cycle_us), so its ticks follow the
        firmware's own grid, which restarts after a skipped cycle."""
        return self._next_cycle_us

    @property
    def obstacle_mask(self) -> int:
        return sum(1 << k for k, slot in enumerate(self._obstacles) if slot.fix is not None)

    @property
    def obstacles(self) -> tuple[ObstacleFix | None, ...]:
        """The fix each slot relays (None: free)."""
        return tuple(slot.fix for slot in self._obstacles)

    @property
    def thrust_limits_n(self) -> tuple[float, float] | None:
        """(lower, upper) force limits in effect, N; None on a board fault."""
        if self._thrust is None:
            return None
        return self._thrust.lower_cn / 100, self._thrust.upper_cn / 100

    def link_counters(self) -> LinkCounters:
        return self._link.port.counters()

    @property
    def host_port(self):
        """The host link's port layer (protocol/port.py): its decoder holds the frame being received."""
        return self._link.port


def _is_u32(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value <= U32


def _finite(sample: ImuSample | PoseFix | ObstacleFix) -> bool:
    """A u32 measurement time and finite numbers everywhere else (a sensor's NaN stops here)."""
    values = []
    for f in dataclasses.fields(sample):
        value = getattr(sample, f.name)
        values += list(value) if isinstance(value, tuple) else [value]
    numbers = all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values)
    return numbers and _is_u32(sample.meas_time_us)


def _obstacle_fields(fix: ObstacleFix) -> dict[str, float | int]:
    a, b, c = fix.semi_axes_m
    p, q, r = fix.exponents
    x, y, z = fix.center_m
    vx, vy, vz = fix.velocity_mps
    return dict(meas_time_us=fix.meas_time_us, shape=fix.shape, semi_a=a, semi_b=b, semi_c=c, exp_p=p, exp_q=q,
                exp_r=r, x=x, y=y, z=z, vx=vx, vy=vy, vz=vz)


def _representable(fix: ObstacleFix) -> bool:
    """Every value fits its OBSTACLE field and the semi-axes are not 0 after rounding."""
    try:
        raws = {name: to_raw(_OBSTACLE_FIELDS[name], value) for name, value in _obstacle_fields(fix).items()}
    except FieldRangeError:
        return False
    return min(raws["semi_a"], raws["semi_b"], raws["semi_c"]) > 0
