"""Byte-exact test vectors, protocol/vectors.json, for every implementation of the protocol.

Each vector gives a message, its sequence number and sender, the field values (physical, as
the decoder produces them), the raw integers, the serial frame and the CAN frames. `rejects`
lists corrupted frames with the counter a conforming decoder must increment. `write()`
regenerates the file from the examples below; `check()` verifies the codecs, the wire version,
the schema hash and the CRC against the file and returns the mismatches, so a change of any of
them shows up as a diff of the file. A file
that cannot be read or does not have the structure above raises `VectorFileError`, whose
message names the file and the entry.
"""

from __future__ import annotations

import dataclasses
import json
import re
import struct
from pathlib import Path
from typing import Any, NoReturn

from protocol import spec
from protocol.can_mapping import CanReassembler, encode_can
from protocol.codec import CODECS_BY_NAME, describe, make
from protocol.crc import CRC_CHECK, CRC_NAME, crc16
from protocol.framing import StreamDecoder, encode_frame

VECTORS_PATH = Path(__file__).resolve().parent / "vectors.json"


class VectorFileError(ValueError):
    """The vector file cannot be read or is not structured as `build()` writes it."""

_EXAMPLES: tuple[tuple[str, int, str | None, dict[str, Any]], ...] = (
    ("HELLO", 0, spec.HOST, dict(wire_version=spec.WIRE_VERSION, role=spec.Role.HOST, sw_major=0,
                                  sw_minor=1, sw_patch=0, n_thrusters=8, max_obstacles=8,
                                  schema_hash=spec.SCHEMA_HASH)),
    ("HELLO", 0, spec.BOARD, dict(wire_version=spec.WIRE_VERSION, role=spec.Role.BOARD, sw_major=1,
                                   sw_minor=2, sw_patch=3, n_thrusters=8, max_obstacles=8,
                                   schema_hash=spec.SCHEMA_HASH)),
    ("HEARTBEAT", 41, spec.BOARD, dict(uptime_ms=123456, mode=spec.Mode.ARMED)),
    ("ACK", 2, spec.BOARD, dict(request_id=spec.BY_NAME["ARM"].id, request_seq=1,
                                 code=spec.AckCode.NOT_HANDSHAKEN)),
    ("TIME_SYNC_REQ", 9, None, dict(t1_host_us=1_000_000)),
    ("TIME_SYNC_RESP", 9, None, dict(t1_host_us=1_000_000, t2_board_rx_us=4_294_000_000,
                                     t3_board_tx_us=4_294_000_250)),
    ("ARM", 1, None, dict(action=spec.ArmAction.ARM)),
    ("THRUSTER_CMD", 200, None, dict(state_time_us=5_000_000, host_cycle=65535, thrust_1=40.0,
                                     thrust_2=-40.0, thrust_3=12.34, thrust_4=-0.01, thrust_5=0.0,
                                     thrust_6=0.005, thrust_7=-0.005, thrust_8=327.67)),
    ("STATE", 255, None, dict(board_time_us=5_000_000, cmd_cycle=65534,
                              flags=spec.StateFlags.ARMED | spec.StateFlags.STATE_VALID | spec.StateFlags.HANDSHAKE_OK,
                              x=10.0, y=10.0, z=10.0, phi=0.0123, theta=-0.5, psi=-3.1416,
                              u=1.5, v=-0.2, w=0.001, p=0.01, q=-0.02, r=0.7)),
    ("OBSTACLE", 3, None, dict(meas_time_us=4_990_000, slot=7, radius=1.5, x=5.0, y=-32.768, z=32.767,
                               vx=0.25, vy=-0.25, vz=0.0)),
    ("STATUS", 60, None, dict(mode=spec.Mode.FAILSAFE, failsafe_reason=spec.FailsafeReason.CMD_TIMEOUT,
                              obstacle_mask=0b1010_0101, crc_errors=1, framing_errors=2, seq_lost=3,
                              late_cmds=4, stale_cmds=5, clipped_outputs=65535, failsafe_count=1)),
)


def _vector(name: str, seq: int, sender: str | None, values: dict[str, Any]) -> dict[str, Any]:
    codec = CODECS_BY_NAME[name]
    message = codec.decode(codec.encode(make(name, **values)))  # quantised, as a decoder sees it
    sender = sender or codec.spec.senders[0]
    return {
        "message": name,
        "seq": seq,
        "sender": sender,
        "fields": dataclasses.asdict(message),
        "raw": dict(zip((f.name for f in codec.spec.fields), codec.raw_values(message))),
        "serial": encode_frame(message, seq).hex(),
        "can": [{"id": f"0x{can_id:03X}", "data": data.hex()} for can_id, data in encode_can(message, seq, sender)],
    }


def _rejects(state_frame: bytes) -> list[dict[str, str]]:
    def corrupt(index: int, value: int) -> bytes:
        frame = bytearray(state_frame)
        frame[index] = value
        return bytes(frame)

    return [
        {"reason": "bad_crc", "bytes": corrupt(-1, state_frame[-1] ^ 0x01).hex()},
        {"reason": "wrong_version", "bytes": corrupt(2, spec.WIRE_VERSION + 1).hex()},
        {"reason": "unknown_id", "bytes": corrupt(3, 0x7F).hex()},
        {"reason": "bad_length", "bytes": corrupt(5, 0xFF).hex()},
        {"reason": "truncated", "bytes": state_frame[:-3].hex()},
    ]


def _hex16(value: int) -> str:
    return f"0x{value:04X}"


def build() -> dict[str, Any]:
    vectors = [_vector(*example) for example in _EXAMPLES]
    state_frame = bytes.fromhex(next(v["serial"] for v in vectors if v["message"] == "STATE"))
    return {
        "wire_version": spec.WIRE_VERSION,
        "schema_hash": f"0x{spec.SCHEMA_HASH:08X}",
        "crc": {"name": CRC_NAME, "input": CRC_CHECK[0].decode(), "check": _hex16(CRC_CHECK[1])},
        "vectors": vectors,
        "rejects": _rejects(state_frame),
    }


def render() -> str:
    return json.dumps(build(), indent=1) + "\n"


def write(path: Path = VECTORS_PATH) -> None:
    """Raises OSError if `path` cannot be written."""
    path.write_text(render())


_HEX = re.compile(r"(?:[0-9a-fA-F]{2})*")
_TYPE_NAMES = {dict: "an object", list: "a list", str: "a string", int: "an integer"}


def shorten(value: Any, limit: int = 40) -> str:
    """`value` for an error message, cut to `limit` characters: a string quoted, anything else as JSON."""
    text = value if isinstance(value, str) else json.dumps(value)
    text = text if len(text) <= limit else text[:limit] + "..."
    return repr(text) if isinstance(value, str) else text


def _received(got: list[Any]) -> str:
    return "[" + ", ".join(f"seq {r.seq} {describe(r.message)}" for r in got) + "]" if got else "nothing"


class _Entry:
    """Validates the members of one JSON object, naming the file and the entry on failure."""

    def __init__(self, path: Path, where: str, value: Any) -> None:
        self.path, self.where = path, where
        if not isinstance(value, dict):
            self.fail(f"expected an object, got {shorten(value)}")
        self.value = value

    def fail(self, problem: str) -> NoReturn:
        raise VectorFileError(f"{self.path}: {self.where}: {problem}")

    def get(self, key: str, kind: type) -> Any:
        if key not in self.value:
            self.fail(f"missing {key!r}")
        item = self.value[key]
        if not isinstance(item, kind) or (kind is int and isinstance(item, bool)):
            self.fail(f"{key!r} must be {_TYPE_NAMES[kind]}, got {shorten(item)}")
        return item

    def hex(self, key: str) -> bytes:
        text = self.get(key, str)
        if not _HEX.fullmatch(text):
            self.fail(f"{key!r} is not a hex string: {shorten(text)}")
        return bytes.fromhex(text)


def _load(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except OSError as error:
        raise VectorFileError(f"{path}: cannot read: {error.strerror or error}") from None
    except (ValueError, RecursionError) as error:  # not UTF-8, not JSON, nested too deep
        raise VectorFileError(f"{path}: not a JSON file: {error}") from None
    if not isinstance(data, dict):
        raise VectorFileError(f"{path}: expected a JSON object at the top level, got {shorten(data)}")
    for key in ("vectors", "rejects"):
        if not isinstance(data.get(key, []), list):
            raise VectorFileError(f"{path}: {key!r} must be a list, got {shorten(data[key])}")
    return data


def _check_vector(path: Path, index: int, raw_vector: Any) -> list[str]:
    entry = _Entry(path, f"vectors[{index}]", raw_vector)
    name = entry.get("message", str)
    entry.where += f" ({name})"
    seq, sender = entry.get("seq", int), entry.get("sender", str)
    fields, raw = entry.get("fields", dict), entry.get("raw", dict)
    serial_bytes = entry.hex("serial")
    can_frames = entry.get("can", list)
    frames = []
    for k, raw_frame in enumerate(can_frames):
        frame = _Entry(path, f"{entry.where} can[{k}]", raw_frame)
        can_id = frame.get("id", str)
        try:
            frames.append((int(can_id, 16), frame.hex("data")))
        except ValueError:
            frame.fail(f"'id' is not a hex number: {shorten(can_id)}")
    where = f"{name} seq {seq} ({sender})"
    codec = CODECS_BY_NAME.get(name)
    if codec is None:
        return [f"{where}: unknown message"]
    try:
        message = make(name, **fields)
        raw_values = codec.raw_values(message)
        serial = encode_frame(message, seq).hex()
        expected_can = encode_can(message, seq, sender)
    except (TypeError, ValueError, OverflowError, struct.error) as error:  # FieldRangeError is a ValueError
        return [f"{where}: cannot encode the vector's fields: {error}"]
    errors = []
    if dict(zip((f.name for f in codec.spec.fields), raw_values)) != raw:
        errors.append(f"{where}: raw values differ")
    if serial != serial_bytes.hex():
        errors.append(f"{where}: serial encodes to {serial}, vector has {serial_bytes.hex()}")
    decoder = StreamDecoder()
    got = decoder.feed(serial_bytes)
    if [r.message for r in got] != [message] or got[0].seq != seq:
        errors.append(f"{where}: serial vector decodes to {_received(got)}")
    if expected_can != frames:
        errors.append(f"{where}: CAN frames differ")
    reassembler = CanReassembler()
    got = [r for can_id, data in frames for r in reassembler.feed(can_id, data)]
    if [r.message for r in got] != [message]:
        errors.append(f"{where}: CAN vector reassembles to {_received(got)}")
    return errors


def check(path: Path = VECTORS_PATH) -> list[str]:
    """Mismatches between the codecs and the vector file (empty: all good).

    Raises VectorFileError if the file cannot be read or an entry is malformed.
    """
    data = _load(path)
    errors = []
    wire_version = data.get("wire_version")
    if type(wire_version) is not int or wire_version != spec.WIRE_VERSION:  # JSON true is not 1
        errors.append(f"wire version {shorten(wire_version)} != {spec.WIRE_VERSION}")
    if data.get("schema_hash") != f"0x{spec.SCHEMA_HASH:08X}":
        errors.append(f"schema hash {shorten(data.get('schema_hash'))} != 0x{spec.SCHEMA_HASH:08X}")
    for index, v in enumerate(data.get("vectors", [])):
        errors += _check_vector(path, index, v)
    for index, raw_reject in enumerate(data.get("rejects", [])):
        entry = _Entry(path, f"rejects[{index}]", raw_reject)
        reason = entry.get("reason", str)
        decoder = StreamDecoder()
        got = decoder.feed(entry.hex("bytes")) + decoder.flush()
        count = getattr(decoder.counters, reason, None)
        if got or count != 1:
            errors.append(f"reject {reason}: decoded {_received(got)}, counter {count}")
    errors += _check_crc(_Entry(path, "crc", data.get("crc")))
    if not data.get("vectors"):
        errors.append("no vectors")
    return errors


def _check_crc(entry: _Entry) -> list[str]:
    """The file's CRC block names our CRC and its check value is what `crc16` computes."""
    name, text, check_value = entry.get("name", str), entry.get("input", str), entry.get("check", str)
    try:
        expected = int(check_value, 16)
    except ValueError:
        entry.fail(f"'check' is not a hex number: {shorten(check_value)}")
    errors = []
    if name != CRC_NAME:
        errors.append(f"crc name {shorten(name)} != {CRC_NAME!r}")
    actual = crc16(text.encode(errors="surrogatepass"))
    if actual != expected:
        errors.append(f"crc of {shorten(text)} is {_hex16(actual)}, the file says {shorten(check_value)}")
    return errors
