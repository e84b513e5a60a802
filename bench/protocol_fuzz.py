"""Fuzz benchmark of the serial frame decoder: throughput and robustness on mutated streams.

    python -m bench.protocol_fuzz [--frames N] [--json OUT]

Measures, with the median of --repeats runs each:
  clean    a stream of valid frames of every message type, fed in 4096-byte pieces;
  mutated  --frames frames (default one million), about half of them mutated (bit flips,
           truncation, duplication, fake start markers with plausible headers, huge lengths,
           garbage between and inside frames), fed in random pieces of 1..1024 bytes;
  peer     pymavlink's MAVLink 2 parser on ATTITUDE messages (40-byte frames) against this
           decoder on STATE messages (39-byte frames), same piece size, same timing loop.
Throughput is timed over the loop that feeds the pieces (and the final flush), the same loop for
both decoders, and given per input frame (`input_frames_per_s`: generated frames, mutated or
not), per decoded frame (`decoded_frames_per_s`) and per byte. The run fails (exit 1) if any
exception escapes the decoder, or if a valid frame was lost other than behind a false accept: a
fake header followed by random bytes passes the 16-bit CRC with probability 2^-16, and without
byte stuffing the frame it overlaps is then lost; both are counted and reported.
"""

from __future__ import annotations

import argparse
import random
import statistics
import sys
import time
from array import array
from collections.abc import Callable, Iterator, Sequence

from bench.machine import machine_info
from bench.output import json_out, write_json
from protocol import spec
from protocol.codec import CODECS, random_raw
from protocol.framing import REJECT_REASONS, StreamDecoder, encode_frame

CLEAN_PIECE = 4096


def random_message(rnd: random.Random, msg_id: int):
    codec = CODECS[msg_id]
    return codec.from_raw(random_raw(codec.spec, rnd))


def frame_pool(rnd: random.Random, ids: list[int]) -> tuple[list, list[bytes]]:
    """256 frames per id, interleaved, sequence numbers 0..255 so the pool can be repeated.
    Entries are (seq, message): distinct, even for ARM, whose payload has two values."""
    entries, frames = [], []
    for seq in range(256):
        for msg_id in ids:
            message = random_message(rnd, msg_id)
            entries.append((seq, message))
            frames.append(encode_frame(message, seq))
    return entries, frames


def pieces(data: bytes, rnd: random.Random | None, size: int = CLEAN_PIECE) -> Iterator[bytes]:
    i = 0
    while i < len(data):
        step = rnd.randint(1, 1024) if rnd is not None else size
        yield data[i : i + step]
        i += step


def timed_decode(feed: Callable[[bytes], Sequence | None], chunks: list[bytes],
                 flush: Callable[[], Sequence] | None = None) -> tuple[float, int]:
    """(seconds, messages decoded) of feeding every chunk, then flushing: the one timing loop
    for this decoder and pymavlink's (whose parse_buffer returns None for nothing)."""
    decoded, t0 = 0, time.perf_counter()
    for chunk in chunks:
        decoded += len(feed(chunk) or ())
    if flush is not None:
        decoded += len(flush())
    return time.perf_counter() - t0, decoded


def timed_ours(chunks: list[bytes]) -> tuple[float, int, StreamDecoder]:
    decoder = StreamDecoder()
    return *timed_decode(decoder.feed, chunks, decoder.flush), decoder


def rate(input_frames: int, decoded_frames: int, n_bytes: int, seconds: float) -> dict[str, float]:
    return {"input_frames_per_s": input_frames / seconds, "decoded_frames_per_s": decoded_frames / seconds,
            "bytes_per_s": n_bytes / seconds, "seconds": seconds}


def median_rates(runs: list[dict[str, float]]) -> dict[str, float]:
    return {key: statistics.median(run[key] for run in runs) for key in runs[0]}


def mutated_stream(rnd: random.Random, frames: list[bytes], n: int) -> tuple[bytes, array, dict[str, int]]:
    """(stream, pool indices of the frames that must decode, in order, mutation counts)."""
    ids = [m.id for m in spec.MESSAGES]
    parts: list[bytes] = []
    intact = array("I")
    kinds = {k: 0 for k in ("clean", "bitflip", "truncate", "duplicate", "fake_sof", "huge_length",
                            "garbage_between", "garbage_inside")}
    for k in range(n):
        index = k % len(frames)
        frame = frames[index]
        kind = rnd.choice(("clean",) * 8 + tuple(kinds)[1:])
        kinds[kind] += 1
        if kind == "bitflip":
            corrupted = bytearray(frame)
            for bit in rnd.sample(range(len(frame) * 8), rnd.randint(1, 3)):  # distinct bits
                corrupted[bit >> 3] ^= 1 << (bit & 7)
            parts.append(bytes(corrupted))
            continue
        if kind == "truncate":
            parts.append(frame[: rnd.randrange(1, len(frame))])
            continue
        if kind == "garbage_inside":
            cut = rnd.randrange(2, len(frame))
            parts.append(frame[:cut] + rnd.randbytes(rnd.randint(1, 8)) + frame[cut:])
            continue
        if kind == "fake_sof":
            msg_id = rnd.choice(ids)
            header = bytes((spec.WIRE_VERSION, msg_id, rnd.randrange(256), CODECS[msg_id].struct.size))
            parts.append(spec.SOF + header + rnd.randbytes(rnd.randint(0, 40)))
        elif kind == "huge_length":
            parts.append(spec.SOF + bytes((spec.WIRE_VERSION, rnd.choice(ids), 0, 0xFF)))
        elif kind == "garbage_between":
            parts.append(rnd.randbytes(rnd.randint(1, 64)))
        parts.append(frame)
        intact.append(index)
        if kind == "duplicate":
            parts.append(frame)
            intact.append(index)
    return b"".join(parts), intact, kinds


def fuzz(frames_n: int, repeats: int, seed: int) -> dict:
    rnd = random.Random(seed)
    ids = [m.id for m in spec.MESSAGES]
    entries, frames = frame_pool(rnd, ids)

    clean_n = min(frames_n, 200_000)
    clean = b"".join(frames[k % len(frames)] for k in range(clean_n))
    clean_chunks = list(pieces(clean, None))
    clean_runs = []
    for _ in range(repeats):
        seconds, decoded, _ = timed_ours(clean_chunks)
        assert decoded == clean_n, (decoded, clean_n)
        clean_runs.append(rate(clean_n, decoded, len(clean), seconds))

    stream, intact, kinds = mutated_stream(rnd, frames, frames_n)
    chunks = list(pieces(stream, rnd))
    mutated_runs, escaped = [], None
    for _ in range(repeats):
        try:
            seconds, decoded, decoder = timed_ours(chunks)
        except Exception as error:  # the point of the benchmark: report, then fail
            escaped = f"{type(error).__name__}: {error}"
            break
        mutated_runs.append(rate(frames_n, decoded, len(stream), seconds))
    result = {
        "seed": seed,
        "pool_frames": len(frames),
        "clean": {"frames": clean_n, "bytes": len(clean), "piece_bytes": CLEAN_PIECE,
                  **median_rates(clean_runs)},
        "mutated": {"frames": frames_n, "bytes": len(stream), "pieces": len(chunks),
                    "mutations": kinds, "escaped_exception": escaped},
    }
    if escaped is None:
        counters = decoder.all_counters()
        result["mutated"] |= median_rates(mutated_runs) | match_intact(chunks, entries, intact) | {
            "valid_frames_expected": len(intact),
            "rejected": {r: counters[r] for r in REJECT_REASONS},
            "counters": counters,
        }
    return result


def match_intact(chunks: list[bytes], entries: list, intact: array, lookahead: int = 16) -> dict[str, int]:
    """Decoded (seq, message) matched in order against the frames left intact; a match a little
    further ahead marks the skipped ones lost. Unmatched decodes are false accepts: either a
    mutated pool frame that came out whole again (a frame cut short and completed by the first
    bytes of the next one), or a CRC collision (not a pool frame at all)."""
    pool = set(entries)
    decoder, k = StreamDecoder(), 0
    counts = {"valid_frames_lost": 0, "false_accepts_pool_frame": 0, "false_accepts_collision": 0}
    for chunk in chunks + [b""]:
        for r in decoder.feed(chunk) if chunk else decoder.flush():
            entry = (r.seq, r.message)
            ahead = next((d for d in range(min(lookahead, len(intact) - k)) if entry == entries[intact[k + d]]), None)
            if ahead is None:
                counts["false_accepts_pool_frame" if entry in pool else "false_accepts_collision"] += 1
            else:
                counts["valid_frames_lost"] += ahead
                k += ahead + 1
    counts["valid_frames_lost"] += len(intact) - k
    counts["false_accepts"] = counts["false_accepts_pool_frame"] + counts["false_accepts_collision"]
    return counts


def peer(frames_n: int, repeats: int, seed: int) -> dict:
    from pymavlink.dialects.v20 import common as mavlink2

    rnd = random.Random(seed)
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    pool = [
        mav.attitude_encode(k, *(rnd.uniform(0.1, 3.0) for _ in range(6))).pack(mav) for k in range(256)
    ]
    mav_stream = b"".join(pool[k % 256] for k in range(frames_n))
    _, state_frames = frame_pool(rnd, [spec.BY_NAME["STATE"].id])
    ours_stream = b"".join(state_frames[k % 256] for k in range(frames_n))
    mav_chunks, ours_chunks = list(pieces(mav_stream, None)), list(pieces(ours_stream, None))
    mav_runs, ours_runs = [], []
    for _ in range(repeats):
        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True
        seconds, decoded = timed_decode(parser.parse_buffer, mav_chunks)
        assert decoded == frames_n, (decoded, frames_n)
        mav_runs.append(rate(frames_n, decoded, len(mav_stream), seconds))
        seconds, decoded, _ = timed_ours(ours_chunks)
        assert decoded == frames_n, (decoded, frames_n)
        ours_runs.append(rate(frames_n, decoded, len(ours_stream), seconds))
    mav_rate, ours_rate = median_rates(mav_runs), median_rates(ours_runs)
    return {
        "frames": frames_n,
        "pymavlink_attitude_40B": mav_rate,
        "auvhil_state_39B": ours_rate,
        "ratio_frames_per_s": ours_rate["decoded_frames_per_s"] / mav_rate["decoded_frames_per_s"],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.protocol_fuzz", description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=1_000_000, help="frames in the mutated stream")
    parser.add_argument("--repeats", type=int, default=3, help="runs per measurement (median reported)")
    parser.add_argument("--peer-frames", type=int, default=50_000, help="frames per peer comparison run")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--json", type=json_out, help="write the results here")
    args = parser.parse_args(argv)

    started = time.perf_counter()
    result = {"machine": machine_info(),
              "fuzz": fuzz(args.frames, args.repeats, args.seed),
              "peer": peer(args.peer_frames, args.repeats, args.seed)}
    result["wall_seconds"] = time.perf_counter() - started
    clean, mutated, versus = result["fuzz"]["clean"], result["fuzz"]["mutated"], result["peer"]
    print(f"clean:   {clean['decoded_frames_per_s']:,.0f} frames/s  {clean['bytes_per_s'] / 1e6:.2f} MB/s")
    if mutated["escaped_exception"] is None:
        print(f"mutated: {mutated['input_frames_per_s']:,.0f} input frames/s, "
              f"{mutated['decoded_frames_per_s']:,.0f} decoded frames/s  {mutated['bytes_per_s'] / 1e6:.2f} MB/s  "
              f"({mutated['frames']:,} input frames, {mutated['bytes']:,} bytes)")
        print(f"         valid frames lost {mutated['valid_frames_lost']} of {mutated['valid_frames_expected']:,}; "
              f"false accepts {mutated['false_accepts']} ({mutated['false_accepts_pool_frame']} cut frames "
              f"completed by the next frame, {mutated['false_accepts_collision']} CRC collisions)")
        print(f"         rejected {mutated['rejected']}")
    print(f"peer:    pymavlink {versus['pymavlink_attitude_40B']['decoded_frames_per_s']:,.0f} frames/s, "
          f"auvhil {versus['auvhil_state_39B']['decoded_frames_per_s']:,.0f} frames/s, "
          f"ratio {versus['ratio_frames_per_s']:.2f}")
    print(f"wall:    {result['wall_seconds']:.1f} s")
    write_json(args.json, result)
    if mutated["escaped_exception"] is not None:
        print(f"FAIL: exception escaped the decoder: {mutated['escaped_exception']}", file=sys.stderr)
        return 1
    if mutated["valid_frames_lost"] > mutated["false_accepts"]:
        print(f"FAIL: {mutated['valid_frames_lost']} valid frames lost, more than the "
              f"{mutated['false_accepts']} false accepts explain", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
