"""The plant link: the board's second serial line, between the interface board and the emulator's
plant (docs/FIRMWARE.md, "The plant link").

On a real vehicle the board's thruster outputs are timer PWM pins and its sensors are an IMU
driver and a positioning receiver. When the board's firmware runs as a separate program (the C
firmware's POSIX build, the STM32F405 image under QEMU or on a real board wired to the bench),
those pins and sensors are one byte stream to the emulator instead: USART2 on the STM32, a second
file descriptor on POSIX. Frames are the host link's (docs/PROTOCOL.md section 2: A5 5A, version,
id, sequence number, length, payload, CRC-16/IBM-3740), with this table of messages and
`PLANT_LINK_VERSION` in the version byte; there is no HELLO exemption (a frame of another version
is `wrong_version`).

emulator -> board: TICK (lockstep: run one firmware tick at this board time, reading the host
link up to a byte horizon), IMU, POSE, OBSTACLE_FIX (sensor samples, stamped in board time). The
first TICK picks the mode: lockstep, or realtime with TICK_START_REALTIME; nothing may be sent before the
board's PLANT_HELLO (its UART is not listening before).
board -> emulator: PLANT_HELLO (once at boot), OUTPUT (the eight pulses after every tick),
RX_FRAME (a host frame has arrived, and where it ends), COUNTERS (on request: after a lockstep
TICK that asks, or after every realtime cycle).

Scaled fields use the host protocol's rule (raw = round half away from zero of value / scale, in
double); 1e-6 resolution keeps a sample as fine as the float32 the Cortex-M4 firmware holds.
The C side is generated from this table (protocol/c_codegen.py); `PlantDecoder` and `encode` are
the emulator's side.
"""

from __future__ import annotations

import zlib
from typing import Any

from protocol import spec
from protocol.codec import MessageCodec
from protocol.crc import crc16
from protocol.framing import HEADER_SIZE, OVERHEAD, Received, StreamDecoder
from protocol.sequence import SeqCounter

PLANT_LINK_VERSION = 2
"""Version byte of every plant-link frame; changes with any change of this table or of what its
messages mean (2: in realtime the board also sends RX_FRAME, OUTPUT after every tick that finished
a host frame, and COUNTERS after every cycle when the first TICK asks)."""

PLANT = "plant"
BOARD = spec.BOARD

PLANT_BAUD = 921600
"""USART2's rate on a real board (a USB-serial adapter): a lockstep cycle's plant traffic (about
200 B each way with an obstacle fix) needs more than 115200 baud gives; QEMU ignores the rate."""

_U = 1e-6  # m, rad, m/s, rad/s: as fine as float32 holds a pool-scale value

TICK_REPORT_COUNTERS = 0x01
"""TICK.flags bit: send COUNTERS after this tick's OUTPUT (on the TICK that starts realtime: after
the OUTPUT of every cycle from then on)."""
TICK_START_REALTIME = 0x02
"""TICK.flags bit of the first TICK only: run in realtime on the board's own clock (the TICK's
time is not used and no tick runs); later TICKs are refused."""
TICK_AWAIT_HOST = 0x04
"""TICK.flags bit, with TICK_START_REALTIME: start at the host's first byte instead of now, so the
firmware boots (and speaks on its host link) when a host is there, as the stub's simulated time
starts with the host's first bytes: a board announcing HELLO into a link nobody has opened yet
loses those frames to the host's open (pyserial discards what waits)."""


def _f(name: str, wire: str, unit: str, doc: str, scale: float | None = None) -> spec.Field:
    return spec.Field(name, wire, unit, doc, scale)


def _vec(names: str, unit: str, what: str, wire: str = "i32") -> tuple[spec.Field, ...]:
    return tuple(_f(n, wire, unit, f"{what}, {n}", _U) for n in names.split())


_COUNTER_NAMES = (
    # firmware (docs/FIRMWARE.md, Introspection)
    "cmds_applied", "cmds_ignored", "late_cmds", "stale_cmds", "clipped_outputs", "failsafe_count",
    "pose_fixes", "sensor_rejects", "imu_samples", "obstacle_fixes", "tx_dropped", "acks_dropped",
    "host_nacks", "foreign_hellos", "cycles_skipped",
    # host link (LINK_STATUS's names)
    "messages_rx", "messages_tx", "bad_crc", "bad_length", "unknown_id", "wrong_version", "truncated",
    "incomplete", "timeout", "seq_lost", "seq_duplicate", "seq_reordered", "seq_resync",
    # plant link and board support: plant frames refused by the framing, messages the board does not
    # take and samples dropped from a full queue; host bytes a full receive buffer lost
    "plant_rejects", "host_rx_overruns",
)

MESSAGES: tuple[spec.Message, ...] = (
    spec.Message(
        0x41, "TICK", (PLANT,),
        "Lockstep: set the board clock to board_time_us and run one firmware tick, with the host "
        "link readable up to rx_horizon (a running count of host-link bytes since boot, mod 2^32). "
        "The first TICK puts the board in lockstep (answered by OUTPUT), or in realtime with flags "
        "bit 1 (no answer; with bit 0 as well, COUNTERS follows every cycle's OUTPUT).",
        (
            _f("board_time_us", "u32", "us", "Board time of this tick (the emulator's simulated time)"),
            _f("rx_horizon", "u32", "B", "Host-link bytes the tick may consume, counted since boot"),
            _f("flags", "u8", "", "Bit 0: send COUNTERS after OUTPUT (realtime: after every cycle's); "
               "bit 1 (first TICK only): start realtime; bit 2 (with bit 1): at the host's first byte"),
        ),
        {},
    ),
    spec.Message(
        0x42, "IMU", (PLANT,),
        "An IMU sample (firmware_stub.sensors.ImuSample): Euler angles and body rates.",
        (_f("meas_time_us", "u32", "us", "Board clock at the measurement"),)
        + _vec("roll pitch yaw", "rad", "Euler angle")
        + _vec("p q r", "rad/s", "Body rate"),
        {},
    ),
    spec.Message(
        0x44, "POSE", (PLANT,),
        "A positioning fix of the vehicle (firmware_stub.sensors.PoseFix), NED.",
        (_f("meas_time_us", "u32", "us", "Board clock at the measurement"),)
        + _vec("north east down", "m", "Position")
        + (_f("yaw", "i32", "rad", "Yaw", _U),),
        {},
    ),
    spec.Message(
        0x47, "OBSTACLE_FIX", (PLANT,),
        "A positioning fix of one obstacle slot (firmware_stub.sensors.ObstacleFix): the "
        "superquadric of eq. (13), centre and velocity, NED; shape EMPTY frees the slot.",
        (
            _f("meas_time_us", "u32", "us", "Board clock at the measurement"),
            _f("slot", "u8", "", "Obstacle slot"),
            _f("shape", "u8", "", "ObstacleShape"),
        )
        + _vec("semi_a semi_b semi_c", "m", "Semi-axis")
        + _vec("exp_p exp_q exp_r", "", "Exponent")
        + _vec("x y z", "m", "Centre")
        + _vec("vx vy vz", "m/s", "Centre velocity"),
        {},
    ),
    spec.Message(
        0x48, "OUTPUT", (BOARD,),
        "The eight pulse widths after a tick, with the board's mode (after every TICK in lockstep; "
        "in realtime after every tick that ran a cycle, finished a host frame (decoded or refused), "
        "or changed the pulses or the mode).",
        (
            _f("board_time_us", "u32", "us", "Board time of the tick"),
            _f("rx_consumed", "u32", "B", "Host-link bytes the firmware has read since boot"),
            _f("mode", "u8", "", "Mode"),
            _f("failsafe_reason", "u8", "", "FailsafeReason"),
            _f("handshake", "u8", "", "0 none, 1 ok, 2 incompatible"),
        ) + tuple(_f(f"pwm_{k}", "u16", "us", f"Pulse width of output {k}") for k in range(1, spec.N_THRUSTERS + 1)),
        {},
    ),
    spec.Message(
        0x4B, "RX_FRAME", (BOARD,),
        "A complete host frame is waiting in the board's receive buffer, unread by the firmware. "
        "rx_end is the running byte count at its end: in lockstep a TICK with rx_horizon >= "
        "rx_end lets the firmware read it; in realtime the next tick reads it (an OUTPUT whose "
        "rx_consumed reaches rx_end says when). Lockstep, msg_id 0 (no message has it): the "
        "buffer is full at rx_end; the host's later bytes wait until a TICK reads up to there.",
        (
            _f("rx_end", "u32", "B", "Host-link byte count at the end of the frame"),
            _f("msg_id", "u8", "", "Its message id; 0: the buffer is full"),
            _f("seq", "u8", "", "Its sequence number"),
            _f("state_time_us", "u32", "us", "THRUSTER_CMD: the state time it answers (0 otherwise)"),
            _f("host_cycle", "u16", "", "THRUSTER_CMD: its host_cycle (0 otherwise)"),
        ),
        {},
    ),
    spec.Message(
        0x4D, "COUNTERS", (BOARD,),
        "The firmware's and the links' counters since boot (each mod 2^32), and the tick's cost.",
        tuple(_f(name, "u32", "", name) for name in _COUNTER_NAMES)
        + (
            _f("tick_cycles_last", "u32", "cycles", "Core-clock cycles the last tick took (SysTick)"),
            _f("tick_cycles_max", "u32", "cycles", "Most core-clock cycles any tick took"),
            _f("stack_used", "u32", "B", "Deepest stack use since boot (STM32: painted stack; 0 where unknown)"),
        ),
        {},
    ),
    spec.Message(
        0x4E, "PLANT_HELLO", (BOARD,),
        "Sent once at boot: which firmware is on the other end.",
        (
            _f("plant_link_version", "u8", "", "PLANT_LINK_VERSION"),
            _f("wire_version", "u8", "", "Host link WIRE_VERSION"),
            _f("sw_major", "u8", "", "Firmware version, major"),
            _f("sw_minor", "u8", "", "Firmware version, minor"),
            _f("sw_patch", "u8", "", "Firmware version, patch"),
            _f("schema_hash", "u32", "", "Host link SCHEMA_HASH"),
            _f("plant_hash", "u32", "", "PLANT_HASH"),
            _f("waits_for_plant", "u8", "",
               "1: the mode comes from the plant's first TICK (lockstep, or realtime with "
               "TICK_START_REALTIME); 0: realtime also starts by itself 200 ms after boot without one"),
        ),
        {},
    ),
)

COUNTER_NAMES = _COUNTER_NAMES
BY_NAME: dict[str, spec.Message] = {m.name: m for m in MESSAGES}
BY_ID: dict[int, spec.Message] = {m.id: m for m in MESSAGES}
CODECS: dict[int, MessageCodec] = {m.id: MessageCodec(m) for m in MESSAGES}
CODECS_BY_NAME: dict[str, MessageCodec] = {c.spec.name: c for c in CODECS.values()}
MAX_FRAME_SIZE = OVERHEAD + max(m.payload_size for m in MESSAGES)


def plant_text() -> str:
    """Canonical text of the table (as spec.schema_text renders a message list)."""
    lines = [f"plant {PLANT_LINK_VERSION}"]
    for m in MESSAGES:
        lines.append(f"{m.id:#04x} {m.name}")
        lines += [f"  {f.name} {f.wire} {f.scale!r}" for f in m.fields]
    return "\n".join(lines) + "\n"


PLANT_HASH = zlib.crc32(plant_text().encode())


def make(name: str, **values: Any) -> Any:
    """A plant-link message by name, e.g. make("TICK", board_time_us=0, rx_horizon=0, flags=0)."""
    return CODECS_BY_NAME[name].cls(**values)


class PlantEncoder:
    """Frames plant-link messages, one sequence counter per message id."""

    def __init__(self) -> None:
        self._seq = SeqCounter()

    def encode(self, message: Any) -> bytes:
        codec = CODECS[message.ID]
        seq = self._seq.next(message.ID)
        payload = codec.encode(message)
        body = bytes((PLANT_LINK_VERSION, message.ID, seq, len(payload))) + payload
        return spec.SOF + body + crc16(body).to_bytes(2, "little")


class PlantDecoder(StreamDecoder):
    """The host link's receiver state machine (docs/PROTOCOL.md 2.1) over this table."""

    codecs = CODECS
    version = PLANT_LINK_VERSION
    version_exempt_id = None


__all__ = ["BY_ID", "BY_NAME", "COUNTER_NAMES", "HEADER_SIZE", "MESSAGES", "PLANT_HASH", "PLANT_LINK_VERSION",
           "PlantDecoder", "PlantEncoder", "Received", "make"]
