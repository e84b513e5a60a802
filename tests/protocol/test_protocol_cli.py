"""`auvhil protocol ...` from the command line: decode, vectors, bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from auvhil.cli import main
from protocol import generate, spec
from protocol.vectors import VECTORS_PATH

REPO = Path(__file__).resolve().parents[2]
VECTORS = json.loads(VECTORS_PATH.read_text())["vectors"]


def serial_of(name: str) -> str:
    return next(v["serial"] for v in VECTORS if v["message"] == name)


def run(capsys, *argv) -> tuple[int, str]:
    code = main(["protocol", *argv])
    out = capsys.readouterr()
    return code, out.out + out.err


def test_help_lists_decode_and_vectors():
    result = subprocess.run([sys.executable, "-m", "auvhil.cli", "protocol", "--help"],
                            cwd=REPO, capture_output=True, text=True, check=True)
    assert "decode" in result.stdout and "vectors" in result.stdout


def test_decode_hex_string_with_garbage_prints_messages_and_counters(capsys):
    bad_length = f" a5 5a {spec.WIRE_VERSION:02x} 21 00 ff "  # a STATE header claiming 255 bytes
    hexdump = "00 ff " + serial_of("STATE") + bad_length + serial_of("ARM") + " a5 5a"
    code, out = run(capsys, "decode", "--hex", hexdump)
    lines = out.splitlines()
    assert code == 0
    assert lines[0].startswith("seq=255 first") and "STATE board_time_us=5000000" in lines[0]
    assert "x=10.000" in lines[0] and "flags=ARMED|STATE_VALID|CMD_LATE" in lines[0]
    assert "ARM action=ARM" in lines[1]
    assert "frames_ok=2" in lines[2] and "bad_length=1" in lines[2] and "truncated=1" in lines[2]
    assert run(capsys, "decode", "--strict", "--hex", hexdump)[0] == 1


def test_decode_binary_capture_file(capsys, tmp_path):
    capture = tmp_path / "capture.bin"
    capture.write_bytes(bytes.fromhex(serial_of("OBSTACLE") + serial_of("STATUS")))
    code, out = run(capsys, "decode", str(capture))
    assert code == 0 and ("OBSTACLE meas_time_us=4990000 slot=7 shape=CYLINDER semi_a=0.250 semi_b=0.250 "
                          "semi_c=65.535 exp_p=1.000 exp_q=1.000 exp_r=8.000 x=5.000") in out
    assert "STATUS mode=FAILSAFE failsafe_reason=CMD_TIMEOUT" in out


def test_decode_shows_undefined_flag_bits(capsys):
    state = bytearray.fromhex(serial_of("STATE"))
    state[6 + 6] = 0x81  # flags: ARMED and a bit no flag defines
    from protocol.crc import crc16

    state[-2:] = crc16(state[2:-2]).to_bytes(2, "little")
    code, out = run(capsys, "decode", "--hex", state.hex())
    assert code == 0 and "flags=ARMED|0x80 " in out


def test_decode_truncated_file_and_garbage_reports_counts_without_traceback(capsys, tmp_path):
    capture = tmp_path / "cut.bin"
    capture.write_bytes(b"\x13\x37" * 50 + bytes.fromhex(serial_of("STATE"))[:-5])
    code, out = run(capsys, "decode", str(capture))
    assert code == 0 and "Traceback" not in out
    assert "frames_ok=0" in out and "truncated=1" in out and "bytes_discarded=134" in out


def test_decode_missing_file_is_a_clear_error(capsys, tmp_path):
    code, out = run(capsys, "decode", str(tmp_path / "nope.bin"))
    assert code == 1 and "cannot read input" in out


def test_decode_candump_log(capsys, tmp_path):
    vector = next(v for v in VECTORS if v["message"] == "THRUSTER_CMD")
    lines = [f"(1700000000.{k:06d}) can0 {f['id'][2:]}#{f['data'].upper()}" for k, f in enumerate(vector["can"])]
    log = tmp_path / "dump.log"
    log.write_text("\n".join(["garbage line", "(1.0) can0 12345678#00"] + lines) + "\n")
    code, out = run(capsys, "decode", "--can", str(log))
    assert code == 0
    assert "seq=200 first     THRUSTER_CMD state_time_us=5000000 host_cycle=65535 thrust_1=40.00" in out
    assert "messages_ok=1" in out and "unknown_id=1" in out and "unreadable_lines=1" in out


def test_decode_candump_counts_remote_frames_as_unknown_and_unfinished_messages_as_incomplete(capsys, tmp_path):
    vector = next(v for v in VECTORS if v["message"] == "STATE")
    first = vector["can"][0]
    log = tmp_path / "dump.log"
    log.write_text(f"(1.000000) can0 110#R\n(1.000100) can0 {first['id'][2:]}#{first['data'].upper()}\n")
    code, out = run(capsys, "decode", "--can", "--strict", str(log))
    assert code == 1 and "unknown_id=1" in out and "incomplete=1" in out and "unreadable_lines=0" in out


def test_decode_python_can_asc_log(capsys, tmp_path):
    import can

    from protocol.can_mapping import to_can_message

    path = tmp_path / "capture.asc"
    with can.Logger(str(path)) as logger:
        for k, f in enumerate(next(v for v in VECTORS if v["message"] == "STATE")["can"]):
            logger(to_can_message(int(f["id"], 16), bytes.fromhex(f["data"]), timestamp=100.0 + k * 1e-4))
    code, out = run(capsys, "decode", "--can", str(path))
    assert code == 0 and "STATE board_time_us=5000000" in out and "messages_ok=1" in out


def test_vectors_check_passes_and_fails_on_a_tampered_file(capsys, tmp_path):
    code, out = run(capsys, "vectors", "--check")
    assert code == 0 and "OK" in out
    tampered = tmp_path / "vectors.json"
    arm = serial_of("ARM")
    tampered.write_text(VECTORS_PATH.read_text().replace(arm, arm[:-1] + ("1" if arm[-1] == "0" else "0")))
    code, out = run(capsys, "vectors", "--check", "--path", str(tampered))
    assert code == 1 and "MISMATCH ARM" in out


@pytest.mark.parametrize("argv, expected", [
    (["encode", "ARM", "action=1", "--seq", "1"], "serial " + serial_of("ARM")),
    (["encode", "ARM", "action=5"], "cannot encode: action"),
    (["budget"], generate.section_budget()),
    (["spec"], "| 0x21 | STATE |"),
])
def test_other_actions(capsys, argv, expected):
    code, out = run(capsys, *argv)
    assert expected in out
    assert code == (2 if "cannot" in expected else 0)


def run_split(capsys, *argv) -> tuple[int, str, str]:
    code = main(["protocol", *argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def tampered(change) -> str:
    """The committed vector file as JSON text, after `change(data)`."""
    data = json.loads(VECTORS_PATH.read_text())
    change(data)
    return json.dumps(data)


def _rename_raw_keys(data) -> None:
    raw = data["vectors"][0]["raw"]
    data["vectors"][0]["raw"] = dict(zip(reversed(list(raw)), raw.values()))  # same values, keys swapped


@pytest.mark.parametrize("change, mismatch", [
    (lambda data: data["crc"].update(check=f"0x{int(data['crc']['check'], 16) ^ 1:04X}"), "MISMATCH crc of '"),
    (lambda data: data["crc"].update(name="CRC-16/XMODEM"), "MISMATCH crc name 'CRC-16/XMODEM'"),
    (lambda data: data.update(wire_version=data["wire_version"] + 1), "MISMATCH wire version"),
    (lambda data: data.update(wire_version=True), "MISMATCH wire version true"),
    (_rename_raw_keys, "MISMATCH HELLO seq 0 (host): raw values differ"),
])
def test_vectors_check_fails_on_a_wrong_crc_block_wire_version_or_raw_keys(capsys, tmp_path, change, mismatch):
    path = tmp_path / "vectors.json"
    path.write_text(tampered(change))
    code, out, err = run_split(capsys, "vectors", "--check", "--path", str(path))
    assert code == 1 and out == f"{path}: 1 mismatches\n" and err.startswith(mismatch), err


def test_decode_candump_line_with_a_bad_timestamp_is_counted_and_the_rest_decoded(capsys, tmp_path):
    arm = next(v for v in VECTORS if v["message"] == "ARM")["can"][0]
    frame = f"{arm['id'][2:]}#{arm['data'].upper()}"
    log = tmp_path / "dump.log"
    log.write_text("\n".join([
        "(1.2.3) can0 080#0001",  # matches the line pattern, but is not a number
        f"({'9' * 400}) can0 080#0001",  # a number, but float() makes it inf
        f"(1700000000.000100) can0 {frame}",
        "(1700000000.000200) can0 080#0001",
    ]) + "\n")
    code, out, err = run_split(capsys, "decode", "--can", str(log))
    assert code == 0 and "Traceback" not in out + err
    assert "1700000000.000100 seq=1   first     ARM action=ARM" in out
    assert "1700000000.000200 seq=0   reordered ARM action=ARM" in out
    assert "messages_ok=2" in out and "unreadable_lines=2" in out
    assert run_split(capsys, "decode", "--can", "--strict", str(log))[0] == 1


@pytest.mark.parametrize("text", ["zz", "0xGG", "a5 5a zz", "\udcff"])
def test_decode_explicit_hex_that_is_not_hex_is_an_error(capsys, text):
    code, out, err = run_split(capsys, "decode", "--hex", text)
    assert code == 1 and out == ""
    assert err.startswith("error: not a hex string: ") and err.count("\n") == 1


def test_decode_explicit_hex_still_accepts_prefixes_and_separators(capsys):
    spaced = " ".join("0x" + serial_of("ARM")[k:k + 2] for k in range(0, len(serial_of("ARM")), 2))
    code, out, _ = run_split(capsys, "decode", "--strict", "--hex", spaced.replace(" 0x5a", ":5a"))
    assert code == 0 and "ARM action=ARM" in out


def test_decode_can_log_that_yields_no_frames_is_reported(capsys, tmp_path):
    misnamed = tmp_path / "capture.asc"  # candump text under python-can's ASC suffix
    misnamed.write_text("(1700000000.000000) can0 080#0001\n" * 3)
    code, out, err = run_split(capsys, "decode", "--can", str(misnamed))
    assert code == 0 and "frames_in=0" in out
    assert f"no CAN frames read from {misnamed} (format guessed from the suffix .asc)" in err
    assert run_split(capsys, "decode", "--can", "--strict", str(misnamed))[0] == 1
    empty = tmp_path / "empty.asc"
    empty.write_text("")
    code, _, err = run_split(capsys, "decode", "--can", "--strict", str(empty))
    assert code == 0 and err == ""


def test_decode_mf4_is_refused_and_not_advertised(capsys, tmp_path):
    mf4 = tmp_path / "capture.mf4"
    mf4.write_bytes(b"MDF     4.10    " + bytes(100))
    code, out, err = run_split(capsys, "decode", "--can", str(mf4))
    assert code == 1 and out == "" and "Traceback" not in err
    assert err == f"error: {mf4}: format not supported: needs asammdf, which auvhil does not ship\n"
    result = subprocess.run([sys.executable, "-m", "auvhil.cli", "protocol", "decode", "--help"],
                            cwd=REPO, capture_output=True, text=True, check=True)
    assert ".asc" in result.stdout and "mf4" not in result.stdout
    assert "mf4" not in (REPO / "docs" / "PROTOCOL.md").read_text().split("## 8.")[1].split("```")[1]


MALFORMED_VECTOR_FILES = [
    ("[]", "expected a JSON object at the top level"),
    ('{"vectors": [1]}', "vectors[0]: expected an object, got 1"),
    ('{"vectors": {}}', "'vectors' must be a list"),
    ('{"rejects": [{"bytes": "zz", "reason": "bad_crc"}]}', "rejects[0]: 'bytes' is not a hex string: 'zz'"),
    ('{"rejects": [{"bytes": "a55a"}]}', "rejects[0]: missing 'reason'"),
    ('{"vectors": [{"message": "ARM", "seq": "1"}]}', "vectors[0] (ARM): 'seq' must be an integer, got '1'"),
    ('{"vectors": [{"message": "ARM", "seq": 1, "sender": "host", "fields": {}, "raw": [], "serial": ""}]}',
     "vectors[0] (ARM): 'raw' must be an object"),
    ('{"vectors": [{"message": "ARM", "seq": 1, "sender": "host", "header_version": 2, "fields": {}, "raw": {},'
     ' "serial": "", "can": [{"id": "0xZZ", "data": ""}]}]}', "vectors[0] (ARM) can[0]: 'id' is not a hex number"),
    ('{"sequences": [{"name": "x", "seqs": [1, 256], "events": [], "counters": {}}]}',
     "sequences[0]: 'seqs' must be integers 0..255"),
    ('{"rounding": [{"message": "STATE", "field": "nope", "value": 1, "raw": 1}]}', "rounding[0]: no field STATE.nope"),
    ('{"can_reassembly": [{"name": "x", "frames": [{"id": "0x110", "data": "00"}]}]}',
     "can_reassembly[0] frames[0]: missing 'time_us'"),
    ("{not json", "not a JSON file"),
    ("[" * 100_000, "not a JSON file"),
]


@pytest.mark.parametrize("text, problem", MALFORMED_VECTOR_FILES)
def test_vectors_check_of_a_malformed_file_is_a_one_line_error(capsys, tmp_path, text, problem):
    path = tmp_path / "vectors.json"
    path.write_text(text)
    code, out, err = run_split(capsys, "vectors", "--check", "--path", str(path))
    assert code == 1 and out == "" and "Traceback" not in err
    assert err.count("\n") == 1 and err.startswith(f"error: {path}: ") and problem in err, err


def test_vectors_check_reports_mismatches_on_stderr_without_reprs(capsys, tmp_path):
    data = json.loads(VECTORS_PATH.read_text())
    data["rejects"][0]["bytes"] = serial_of("ARM")  # a valid frame: decodes instead of rejecting
    data["vectors"][0]["fields"]["role"] = 2
    path = tmp_path / "vectors.json"
    path.write_text(json.dumps(data))
    code, out, err = run_split(capsys, "vectors", "--check", "--path", str(path))
    assert code == 1 and out == f"{path}: 6 mismatches\n"  # 5 for the HELLO vector, 1 reject
    assert "MISMATCH reject bad_crc: decoded [seq 1 ARM action=ARM], counter 0" in err
    assert "Received(" not in err and "<SeqEvent" not in err


def test_vectors_check_of_a_directory_is_a_clear_error(capsys, tmp_path):
    code, out, err = run_split(capsys, "vectors", "--check", "--path", str(tmp_path))
    assert code == 1 and out == "" and err.startswith(f"error: {tmp_path}: cannot read: ")


@pytest.mark.parametrize("where", ["afile/x.json", "adir"])
def test_vectors_write_to_an_unwritable_path_is_a_clear_error(capsys, tmp_path, where):
    (tmp_path / "afile").write_text("")
    (tmp_path / "adir").mkdir()
    path = tmp_path / where
    code, out, err = run_split(capsys, "vectors", "--write", "--path", str(path))
    assert code == 1 and out == "" and "Traceback" not in err
    assert err.startswith(f"error: cannot write {path}: ") and err.count("\n") == 1


def test_generate_to_an_unwritable_path_is_a_clear_error_and_writes_nothing(capsys, tmp_path, monkeypatch):
    from protocol import generate, spec

    (tmp_path / "afile").write_text("")
    doc = tmp_path / "PROTOCOL.md"
    doc.write_text(generate.DOC_PATH.read_text().replace("| 0x21 | STATE |", "| 0x21 | OLD |"))
    before = doc.read_text()
    monkeypatch.setattr(generate, "DOC_PATH", doc)
    monkeypatch.setattr(generate, "DBC_PATH", tmp_path / "afile" / "auvhil.dbc")
    code, out, err = run_split(capsys, "generate")
    assert code == 1 and out == "" and "Traceback" not in err
    assert err == f"error: cannot write {tmp_path / 'afile' / 'auvhil.dbc'}: Not a directory\n"
    assert doc.read_text() == before
    monkeypatch.setattr(generate, "DOC_PATH", tmp_path / "missing.md")
    code, _, err = run_split(capsys, "generate", "--check")
    assert code == 1 and err.startswith(f"error: cannot read {tmp_path / 'missing.md'}: ")


def test_fuzz_bench_with_an_unwritable_json_path_fails_before_running(capsys, tmp_path):
    from bench import protocol_fuzz

    (tmp_path / "afile").write_text("")
    with pytest.raises(SystemExit) as exit_:   # a usage error (bench/output.py), before any measuring
        protocol_fuzz.main(["--json", str(tmp_path / "afile" / "out.json")])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and "Traceback" not in err
    assert f"argument --json: {tmp_path / 'afile'}: cannot use as an output directory" in err


class _LineCounter:
    """A stdout that keeps only the line count and the last line: the test measures our memory."""

    def __init__(self) -> None:
        self.lines, self.last, self._tail = 0, "", ""

    def write(self, text: str) -> int:
        self._tail += text
        *done, self._tail = self._tail.split("\n")
        if done:
            self.lines += len(done)
            self.last = done[-1]
        return len(text)

    def flush(self) -> None:
        pass


def test_decode_a_large_hex_capture_is_linear_in_memory(tmp_path, monkeypatch):
    import tracemalloc

    frame = bytes.fromhex(serial_of("STATE"))
    line = " ".join(f"0x{b:02X}" for b in frame) + "\n"  # 0x prefixes and separators to strip
    monkeypatch.setattr(sys, "stdout", _LineCounter())
    main(["protocol", "decode", "--hex", serial_of("STATE")])  # the lazy imports, not measured below
    peaks, sizes = [], []
    for n in (100_000 // len(line), 200_000 // len(line)):  # 300 KB in all
        capture = tmp_path / f"capture{n}.hex"
        capture.write_text(line * n)
        out = _LineCounter()
        monkeypatch.setattr(sys, "stdout", out)
        tracemalloc.start()
        try:
            code = main(["protocol", "decode", "--strict", str(capture)])
            peaks.append(tracemalloc.get_traced_memory()[1])
        finally:
            tracemalloc.stop()
        sizes.append(capture.stat().st_size)
        assert code == 0
        assert out.lines == n + 1 and f"frames_ok={n} " in out.last and "bytes_discarded=0" in out.last
        assert peaks[-1] < 10 * sizes[-1], f"peak {peaks[-1] / 1e6:.2f} MB for a {sizes[-1] / 1e6:.2f} MB capture"
    # Linear: twice the capture, about twice the peak (measured 2.0); quadratic would be 4x.
    assert peaks[1] / peaks[0] < 1.25 * sizes[1] / sizes[0], (peaks, sizes)


def test_hex_detection_matches_the_token_grammar():
    from auvhil.cmd_protocol import _hex_to_bytes, _is_hex_text

    for text in [b"", b" \n", b"0xa5 0X5a", b"a5:5a,01-02", b"00x1", b"0x0x", b"a0xb"]:
        assert _is_hex_text(text), text
    for text in [b"x1", b"0xx1", b"a5 zz", b"(1.0) can0 080#0001", b"\xa5\x5a", b"g"]:
        assert not _is_hex_text(text), text
    assert _hex_to_bytes(b"0xa5 0X5a:01,02-0\n") == (bytes.fromhex("a55a0102"), 1)


def test_decode_file_with_no_frames_warns_and_fails_only_when_strict(capsys, tmp_path):
    candump = tmp_path / "dump.log"  # a CAN log given without --can
    candump.write_text("(1700000000.000000) can0 110#0300000000000000\n" * 3)
    code, out, err = run_split(capsys, "decode", str(candump))
    assert code == 0 and "frames_ok=0" in out
    assert err == f"warning: no frames found in {candump} (is it a CAN log? use --can)\n"
    assert run_split(capsys, "decode", "--strict", str(candump))[0] == 1
    empty = tmp_path / "empty.bin"
    empty.write_bytes(b"")
    code, out, err = run_split(capsys, "decode", str(empty))
    assert code == 0 and "frames_ok=0" in out and err == f"warning: no frames found in {empty} (it is empty)\n"
    assert run_split(capsys, "decode", "--strict", str(empty))[0] == 1
    noise = tmp_path / "noise.bin"
    noise.write_bytes(bytes(range(256)) * 4)
    code, _, err = run_split(capsys, "decode", str(noise))
    assert code == 0 and err == f"warning: no frames found in {noise}\n"
    hexdump = tmp_path / "capture.hex"
    hexdump.write_text(serial_of("ARM") + "\n")
    code, _, err = run_split(capsys, "decode", "--strict", str(hexdump))
    assert code == 0 and err == ""


@pytest.mark.parametrize("argv, problem", [
    (["ARM", "action"], "expected FIELD=VALUE, got 'action'"),
    (["ARM", "action=1", "action=0"], "field action given twice"),
    (["ARM", "action="], "action: expected a number, got ''"),
    (["--sender", "board", "HELLO"], "HELLO requires role=VALUE, one of HOST=1, BOARD=2"),
])
def test_encode_bad_fields_are_named(capsys, argv, problem):
    code, out, err = run_split(capsys, "encode", *argv)
    assert code == 2 and out == "" and err == f"cannot encode: {problem}\n"


@pytest.mark.parametrize("argv", [
    ["ARM", "--seq", "1", "action=1"],
    ["ARM", "action=1", "--seq", "1"],
    ["--seq", "1", "ARM", "action=ARM"],
    ["ARM", "--seq=1", "action=arm", "--sender", "host"],
])
def test_encode_options_may_come_anywhere(capsys, argv):
    code, out, err = run_split(capsys, "encode", *argv)
    assert code == 0 and err == "" and out.startswith("serial " + serial_of("ARM") + "\n")


def test_encode_hello_with_its_required_field(capsys):
    code, out, _ = run_split(capsys, "encode", "--sender", "board", "HELLO", "role=BOARD", "--seq", "2")
    assert code == 0 and out.startswith("serial ") and "can    708#" in out
