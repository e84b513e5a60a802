"""`auvhil protocol ...` from the command line: decode, vectors, bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from auvhil.cli import main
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
    hexdump = "00 ff " + serial_of("STATE") + " a5 5a 01 21 00 ff " + serial_of("ARM") + " a5 5a"
    code, out = run(capsys, "decode", "--hex", hexdump)
    lines = out.splitlines()
    assert code == 0
    assert lines[0].startswith("seq=255 first") and "STATE board_time_us=5000000" in lines[0]
    assert "x=10.000" in lines[0] and "flags=ARMED|STATE_VALID|HANDSHAKE_OK" in lines[0]
    assert "ARM action=ARM" in lines[1]
    assert "frames_ok=2" in lines[2] and "bad_length=1" in lines[2] and "truncated=1" in lines[2]
    assert run(capsys, "decode", "--strict", "--hex", hexdump)[0] == 1


def test_decode_binary_capture_file(capsys, tmp_path):
    capture = tmp_path / "capture.bin"
    capture.write_bytes(bytes.fromhex(serial_of("OBSTACLE") + serial_of("STATUS")))
    code, out = run(capsys, "decode", str(capture))
    assert code == 0 and "OBSTACLE meas_time_us=4990000 slot=7 radius=1.500" in out
    assert "STATUS mode=FAILSAFE failsafe_reason=CMD_TIMEOUT" in out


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
    (["budget"], "42.7% margin"),
    (["spec"], "| 0x21 | STATE |"),
])
def test_other_actions(capsys, argv, expected):
    code, out = run(capsys, *argv)
    assert expected in out
    assert code == (2 if "cannot" in expected else 0)
