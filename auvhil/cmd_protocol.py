"""`auvhil protocol`: decode captures, check the test vectors, show the spec and budget."""

from __future__ import annotations

import argparse
import math
import re
import sys
from pathlib import Path

HELP = "host <-> board wire protocol: decode captures, check vectors, show spec and budget"

_HEX_TEXT = re.compile(rb"^(?:\s|0x|0X|[0-9a-fA-F]|[:,-])*$")
# candump -l / -L: "(1700000000.123456) can0 110#0102..."; plain candump output is accepted too.
_CANDUMP = re.compile(r"^\s*(?:\((?P<ts>[0-9.]+)\)\s+)?(?:\S+\s+)?(?P<id>[0-9A-Fa-f]{1,8})#(?P<data>[0-9A-Fa-f]*)\s*$")
# Read with python-can's LogReader, chosen by the file's suffix.
_PYTHON_CAN_LOGS = (".asc", ".blf", ".csv", ".trc")
# Suffixes python-can knows but this project cannot read: suffix -> why.
_UNSUPPORTED_CAN_LOGS = {".mf4": "needs asammdf, which auvhil does not ship"}


class InputError(Exception):
    """Bad input the command refuses as a whole: one line on stderr, exit 1."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)

    decode = sub.add_parser("decode", help="decode a serial or CAN capture to readable messages")
    decode.add_argument("input", nargs="?", help="capture file (hex text or binary), '-' for stdin")
    decode.add_argument("--hex", help="decode this hex string instead of a file (an error if it is not hex)")
    decode.add_argument("--can", action="store_true",
                        help="input is a CAN log: candump '(ts) can0 110#DATA', or by suffix "
                             + "/".join(_PYTHON_CAN_LOGS) + " (python-can)")
    decode.add_argument("--binary", action="store_true", help="treat the file as raw bytes, even if it looks like hex")
    decode.add_argument("--strict", action="store_true",
                        help="exit 1 if anything was rejected or nothing could be read")

    vectors = sub.add_parser("vectors", help="check or rewrite protocol/vectors.json")
    mode = vectors.add_mutually_exclusive_group(required=True)
    mode.add_argument("--check", action="store_true", help="verify the codecs against the vectors (exit 1 on mismatch)")
    mode.add_argument("--write", action="store_true", help="regenerate the vectors from the codecs")
    vectors.add_argument("--path", type=Path, help="vector file (default protocol/vectors.json)")

    encode = sub.add_parser("encode", help="encode one message, e.g. encode ARM action=1")
    encode.add_argument("name", help="message name, e.g. STATE")
    encode.add_argument("fields", nargs="*", metavar="FIELD=VALUE")
    encode.add_argument("--seq", type=int, default=0)
    encode.add_argument("--sender", choices=("host", "board"), help="for HELLO, HEARTBEAT, ACK on CAN")

    sub.add_parser("spec", help="print the message table and field layouts")
    sub.add_parser("budget", help="print the serial bandwidth budget")
    generate = sub.add_parser("generate", help="rewrite protocol/auvhil.dbc and the tables in docs/PROTOCOL.md")
    generate.add_argument("--check", action="store_true", help="exit 1 if they are out of date")


def run(args: argparse.Namespace) -> int:
    return {
        "decode": _decode,
        "vectors": _vectors,
        "encode": _encode,
        "spec": _spec,
        "budget": _budget,
        "generate": _generate,
    }[args.action](args)


def _read_input(args: argparse.Namespace) -> bytes:
    if args.hex is not None:
        return args.hex.encode(errors="surrogateescape")  # argv bytes that are not UTF-8 survive
    if args.input in (None, "-"):
        return sys.stdin.buffer.read()
    return Path(args.input).read_bytes()


def _error(message: str) -> None:
    print(f"error: {message}", file=sys.stderr)


def _shorten(text: str, limit: int = 40) -> str:
    return repr(text if len(text) <= limit else text[:limit] + "...")


def _hex_to_bytes(text: bytes) -> tuple[bytes, int]:
    """The bytes of hex text, and how many trailing digits were dropped (0 or 1)."""
    cleaned = re.sub(rb"0[xX]|[\s:,-]", b"", text)
    dropped = len(cleaned) % 2
    if dropped:
        print("note: odd number of hex digits, last digit ignored", file=sys.stderr)
        cleaned = cleaned[:-1]
    return bytes.fromhex(cleaned.decode()), dropped


def _print_counters(counters: dict[str, int]) -> None:
    print("counters: " + " ".join(f"{k}={v}" for k, v in counters.items()))


def _decode(args: argparse.Namespace) -> int:
    try:
        raw = _read_input(args)
    except OSError as error:
        print(f"cannot read input: {error}", file=sys.stderr)
        return 1
    try:
        if args.can:
            return _decode_can(args, raw)
        return _decode_serial(args, raw)
    except InputError as error:
        _error(str(error))
        return 1


def _decode_serial(args: argparse.Namespace, raw: bytes) -> int:
    from protocol.codec import describe
    from protocol.framing import REJECT_REASONS, StreamDecoder

    if args.hex is not None and not _HEX_TEXT.match(raw):
        # Given explicitly as hex: never fall back to decoding the text as raw bytes.
        raise InputError(f"not a hex string: {_shorten(args.hex)}")
    dropped = 0
    if args.hex is not None or (not args.binary and _HEX_TEXT.match(raw)):
        data, dropped = _hex_to_bytes(raw)
    else:
        data = raw
    decoder = StreamDecoder()
    for received in decoder.feed(data) + decoder.flush():
        print(f"seq={received.seq:<3} {received.seq_event.value:<9} {describe(received.message)}")
    counters = decoder.all_counters()
    _print_counters(counters)
    rejected = sum(counters[r] for r in REJECT_REASONS) + counters["bytes_discarded"] + dropped
    return 1 if args.strict and rejected else 0


def _can_frames(args: argparse.Namespace, raw: bytes) -> tuple[list[tuple[int, bytes, float]], int]:
    """(arbitration_id, data, timestamp) of every readable frame, and the unreadable line count.

    Frames the protocol cannot carry (extended ids) get id -1, which the reassembler counts as
    an unknown id.
    """
    suffix = _can_log_suffix(args)
    if suffix in _UNSUPPORTED_CAN_LOGS:
        raise InputError(f"{args.input}: format not supported: {_UNSUPPORTED_CAN_LOGS[suffix]}")
    if suffix in _PYTHON_CAN_LOGS:
        import can

        from protocol.can_mapping import from_can_message

        frames = []
        try:
            for msg in can.LogReader(args.input):
                can_id, data, timestamp = from_can_message(msg)
                frames.append((can_id, data, float(timestamp)))
        except Exception as error:  # python-can's readers raise anything on a damaged file
            print(f"log reader stopped: {type(error).__name__}: {error}", file=sys.stderr)
            return frames, 1
        return frames, 0
    frames, unreadable = [], 0
    for line in raw.decode(errors="replace").splitlines():
        frame = _candump_frame(line)
        if frame is None:
            unreadable += bool(line.strip())
        else:
            frames.append(frame)
    return frames, unreadable


def _can_log_suffix(args: argparse.Namespace) -> str:
    """The lower-case suffix of the input file ('' for --hex and stdin)."""
    if args.hex is not None or args.input in (None, "-"):
        return ""
    return Path(args.input).suffix.lower()


def _candump_frame(line: str) -> tuple[int, bytes, float] | None:
    """(arbitration_id, data, timestamp) of one candump line, None if it is not readable."""
    match = _CANDUMP.match(line)
    if match is None or len(match["data"]) % 2 or len(match["data"]) > 16:
        return None
    try:
        timestamp = float(match["ts"] or 0.0)  # the pattern admits "1.2.3"
    except ValueError:
        return None
    if not math.isfinite(timestamp):  # 400 digits: inf
        return None
    can_id = int(match["id"], 16) if len(match["id"]) <= 3 else -1
    return can_id, bytes.fromhex(match["data"]), timestamp


def _decode_can(args: argparse.Namespace, raw: bytes) -> int:
    from protocol.can_mapping import CanReassembler
    from protocol.codec import describe

    reassembler = CanReassembler()
    frames, unreadable = _can_frames(args, raw)
    nothing_read = not frames and raw.strip() != b""
    if nothing_read:
        suffix = _can_log_suffix(args)
        how = f"format guessed from the suffix {suffix}" if suffix in _PYTHON_CAN_LOGS else "read as candump text"
        source = args.input if args.hex is None and args.input not in (None, "-") else "the input"
        print(f"warning: no CAN frames read from {source} ({how})", file=sys.stderr)
    for can_id, data, timestamp in frames:
        for received in reassembler.feed(can_id, data, timestamp or None):
            print(f"{timestamp:.6f} seq={received.seq:<3} {received.seq_event.value:<9} "
                  f"{describe(received.message)}")
    counters = reassembler.all_counters() | {"unreadable_lines": unreadable}
    _print_counters(counters)
    rejected = unreadable + sum(counters[k] for k in ("unknown_id", "bad_length", "incomplete", "timeout"))
    return 1 if args.strict and (rejected or nothing_read) else 0


def _vectors(args: argparse.Namespace) -> int:
    from protocol import vectors

    path = args.path or vectors.VECTORS_PATH
    if args.write:
        try:
            vectors.write(path)
        except OSError as error:
            _error(f"cannot write {path}: {error.strerror or error}")
            return 1
        print(f"wrote {path}")
        return 0
    try:
        errors = vectors.check(path)
    except vectors.VectorFileError as error:
        _error(str(error))
        return 1
    for error in errors:
        print(f"MISMATCH {error}", file=sys.stderr)
    print(f"{path}: {'OK' if not errors else f'{len(errors)} mismatches'}")
    return 1 if errors else 0


def _parse_value(text: str) -> int | float:
    try:
        return int(text, 0)
    except ValueError:
        return float(text)


def _encode(args: argparse.Namespace) -> int:
    from protocol.can_mapping import encode_can
    from protocol.codec import CODECS_BY_NAME, FieldRangeError
    from protocol.framing import encode_frame

    codec = CODECS_BY_NAME.get(args.name.upper())
    if codec is None:
        print(f"unknown message {args.name!r}; known: {', '.join(CODECS_BY_NAME)}", file=sys.stderr)
        return 2
    values = {f.name: (0 if f.scale is None else 0.0) for f in codec.spec.fields}
    try:
        for item in args.fields:
            name, _, text = item.partition("=")
            if name not in values:
                raise FieldRangeError(f"{codec.spec.name} has no field {name!r}")
            values[name] = _parse_value(text)
        message = codec.cls(**values)
        print("serial", encode_frame(message, args.seq).hex())
        for can_id, data in encode_can(message, args.seq, args.sender):
            print(f"can    {can_id:03X}#{data.hex().upper()}")
    except ValueError as error:
        print(f"cannot encode: {error}", file=sys.stderr)
        return 2
    return 0


def _spec(args: argparse.Namespace) -> int:
    from protocol import generate

    print(generate.section_messages())
    print()
    print(generate.section_fields())
    return 0


def _budget(args: argparse.Namespace) -> int:
    from protocol import generate

    print(generate.section_budget())
    return 0


def _generate(args: argparse.Namespace) -> int:
    from protocol import generate

    return generate.main(["--check"] if args.check else [])
