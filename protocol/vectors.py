"""Byte-exact test vectors, protocol/vectors.json, for every implementation of the protocol.

Each vector gives a message, its sequence number and sender, the field values (physical, as
the decoder produces them), the raw integers, the serial frame and the CAN frames. `rejects`
lists corrupted frames with the counter a conforming decoder must increment. `write()`
regenerates the file from the examples below; `check()` verifies the codecs against the file
and returns the mismatches, so a change of the codecs shows up as a diff of the file.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from protocol import spec
from protocol.can_mapping import CanReassembler, encode_can
from protocol.codec import CODECS_BY_NAME, make
from protocol.crc import CRC_CHECK, CRC_NAME
from protocol.framing import StreamDecoder, encode_frame

VECTORS_PATH = Path(__file__).resolve().parent / "vectors.json"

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


def build() -> dict[str, Any]:
    vectors = [_vector(*example) for example in _EXAMPLES]
    state_frame = bytes.fromhex(next(v["serial"] for v in vectors if v["message"] == "STATE"))
    return {
        "wire_version": spec.WIRE_VERSION,
        "schema_hash": f"0x{spec.SCHEMA_HASH:08X}",
        "crc": {"name": CRC_NAME, "input": CRC_CHECK[0].decode(), "check": f"0x{CRC_CHECK[1]:04X}"},
        "vectors": vectors,
        "rejects": _rejects(state_frame),
    }


def render() -> str:
    return json.dumps(build(), indent=1) + "\n"


def write(path: Path = VECTORS_PATH) -> None:
    path.write_text(render())


def _check_vector(v: dict[str, Any]) -> list[str]:
    name, seq = v["message"], v["seq"]
    where = f"{name} seq {seq} ({v['sender']})"
    codec = CODECS_BY_NAME.get(name)
    if codec is None:
        return [f"{where}: unknown message"]
    errors = []
    message = make(name, **v["fields"])
    if list(codec.raw_values(message)) != list(v["raw"].values()):
        errors.append(f"{where}: raw values differ")
    serial = encode_frame(message, seq).hex()
    if serial != v["serial"]:
        errors.append(f"{where}: serial encodes to {serial}, vector has {v['serial']}")
    decoder = StreamDecoder()
    got = decoder.feed(bytes.fromhex(v["serial"]))
    if [r.message for r in got] != [message] or got[0].seq != seq:
        errors.append(f"{where}: serial vector decodes to {got}")
    frames = [(int(f["id"], 16), bytes.fromhex(f["data"])) for f in v["can"]]
    if encode_can(message, seq, v["sender"]) != frames:
        errors.append(f"{where}: CAN frames differ")
    reassembler = CanReassembler()
    got = [r for can_id, data in frames for r in reassembler.feed(can_id, data)]
    if [r.message for r in got] != [message]:
        errors.append(f"{where}: CAN vector reassembles to {got}")
    return errors


def check(path: Path = VECTORS_PATH) -> list[str]:
    """Mismatches between the codecs and the vector file (empty: all good)."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        return [f"{path}: {error}"]
    errors = []
    if data.get("schema_hash") != f"0x{spec.SCHEMA_HASH:08X}":
        errors.append(f"schema hash {data.get('schema_hash')} != 0x{spec.SCHEMA_HASH:08X}")
    for v in data.get("vectors", []):
        try:
            errors += _check_vector(v)
        except (KeyError, TypeError, ValueError) as error:
            errors.append(f"vector {v.get('message')!r}: malformed ({error!r})")
    for r in data.get("rejects", []):
        decoder = StreamDecoder()
        got = decoder.feed(bytes.fromhex(r["bytes"])) + decoder.flush()
        count = getattr(decoder.counters, r["reason"], None)
        if got or count != 1:
            errors.append(f"reject {r['reason']}: decoded {got}, counter {count}")
    if not data.get("vectors"):
        errors.append("no vectors")
    return errors
