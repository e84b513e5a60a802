"""The conformance suite against the C firmware: its host build (`auvhil-fw`) and its STM32F405
image under QEMU, each started by emulator/bench_board.py (realtime, the sensors of a vehicle at
rest on its plant link) and tested across its pty exactly as a real board on a serial port. The
rules skipped are the ones no host link can reach (the same as for the stub's board process) and
every other passes; a failure on a loaded machine is re-run alone (test_conformance_cli.py says
why): once for the host build, up to three times under QEMU.

Under QEMU a host frame's bytes reach the image as QEMU's threads are scheduled, up to 15 ms
apart, so the QEMU build ends a partial frame after 20 ms of silence instead of the protocol's
2 ms (LINK-SER-3), which this suite cannot judge there: the rule is judged on the host build, and
tests/firmware_c/test_c_stm32.py checks the QEMU build's 20 ms (docs/FIRMWARE.md, "Bytes under
QEMU"; docs/CONFORMANCE.md, "The C firmware")."""

from __future__ import annotations

import subprocess
import sys

import pytest
from test_conformance_cli import BOARD_IDS, ROOT, passes_across_a_real_link

from emulator.board_process import missing_tools

BOARD = f"{sys.executable} -m emulator.bench_board --firmware"
SKIPPED_ON_A_SERIAL_LINK = {i for i in BOARD_IDS if i.startswith("LINK-CAN-")} | {
    "BOARD-EST-2", "BOARD-EST-3", "BOARD-EST-5", "BOARD-OBS-1", "BOARD-OBS-2", "BOARD-OBS-3", "BOARD-OBS-4",
    "BOARD-FLT-1"}


QEMU_NOT_HONOURED = {
    "LINK-SER-3": "the QEMU build's idle-line time is 20 ms, not 2 ms: QEMU hands a frame's bytes over as its "
                  "threads are scheduled (judged on the host build; the QEMU build's 20 ms in test_c_stm32.py)"}


def passes_every_rule_a_serial_link_can_reach(tmp_path, firmware: str, failing_first: int, reruns: int = 1,
                                              not_honoured: dict[str, str] | None = None) -> None:
    skip = [a for i, why in (not_honoured or {}).items() for a in ("--skip", i, why)]
    suite = passes_across_a_real_link(tmp_path, "--board-command", f"{BOARD} {firmware}", *skip, reruns=reruns)
    cases = list(suite.iter("testcase"))
    skipped = {c.get("name") for c in cases if c.find("skipped") is not None}
    assert skipped == SKIPPED_ON_A_SERIAL_LINK | set(not_honoured or ())
    judged = [c for c in cases if c.find("skipped") is None]   # passed, or failed once and passed alone
    passed_first = [c for c in judged if c.find("failure") is None and c.find("error") is None]
    assert len(judged) == len(BOARD_IDS) - len(skipped) >= 50
    assert len(passed_first) >= len(judged) - failing_first, [c.get("name") for c in judged if c not in passed_first]


def test_the_c_firmwares_host_build_passes_every_rule_a_serial_link_can_reach(tmp_path):
    out = subprocess.run(["make", "-s", "fw-host"], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    passes_every_rule_a_serial_link_can_reach(tmp_path, "c", failing_first=3)


@pytest.mark.skipif(missing_tools() is not None, reason=str(missing_tools()))
def test_the_stm32_image_under_qemu_passes_every_rule_a_serial_link_can_reach(tmp_path):
    out = subprocess.run(["make", "-s", "fw-stm32"], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    passes_every_rule_a_serial_link_can_reach(tmp_path, "qemu", failing_first=8, reruns=3,
                                              not_honoured=QEMU_NOT_HONOURED)


def test_the_bench_board_refuses_the_in_process_stub_and_a_missing_device():
    run = [sys.executable, "-m", "emulator.bench_board", "--firmware"]
    out = subprocess.run([*run, "python"], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert out.returncode == 2 and "the bench board is an external one" in out.stderr
    out = subprocess.run([*run, "serial:/dev/null,/nonexistent/plant"], capture_output=True, text=True, cwd=ROOT,
                         timeout=60)
    assert out.returncode == 2 and "/nonexistent/plant: cannot open the plant link" in out.stderr
