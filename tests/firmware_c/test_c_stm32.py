"""The STM32F405 image (build/fw/stm32): it builds with Debian's gcc-arm-none-eabi and stays
within the budget (32 KiB flash, 8 KiB RAM with its stack), and under qemu-system-arm
-M netduinoplus2 it flies the POSIX program's lockstep session (test_c_program.py): it answers
HELLO with a compatible HELLO, refuses ARM before a heartbeat, streams STATE once the plant link
gives it sensors, clamps +-60 N and counts it, goes neutral within CMD_TIMEOUT_MS plus a tick.
Its float32 estimator's STATE stays within a wire resolution of the double stub's on the same
input; every other frame is the same. In realtime (no TICK) its own clock drives it (TIM2's
counter, TIM5's wake-ups), at the wall clock's rate under plant traffic, and every byte value
reaches its USARTs (QEMU's mux chardev passes its escape character)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from cfirmware import ROOT
from emulator.board_process import missing_tools, qemu_board
from test_c_program import check_session, fly, fly_realtime, replay_through_the_stub

from protocol import plant_link
from protocol.codec import CODECS_BY_NAME, make
from protocol.framing import StreamDecoder, encode_frame

STM32 = ROOT / "build" / "fw" / "stm32"
IMAGE = STM32 / "auvhil_fw_qemu.elf"
U32 = 0xFFFF_FFFF


@pytest.fixture(scope="module")
def images():
    why = missing_tools()
    if why:
        pytest.skip(why)
    out = subprocess.run(["make", "-s", "fw-stm32", f"PYTHON={sys.executable}"], cwd=ROOT, capture_output=True,
                         text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    return json.loads((STM32 / "size.json").read_text())


def test_both_images_build_within_the_budget(images):
    assert set(images) == {"auvhil_fw_qemu.elf", "auvhil_fw_board.elf"}
    for name, size in images.items():
        assert size["flash_bytes"] <= 32 * 1024 and size["ram_bytes"] <= 8 * 1024, (name, size)
        assert size["sections"][".stack"] >= 2048  # the RAM figure holds the stack
    assert (STM32 / "auvhil_fw_board.bin").stat().st_size == images["auvhil_fw_board.elf"]["flash_bytes"]


def test_the_image_flies_the_lockstep_session_under_qemu(images):
    with qemu_board(IMAGE) as link:
        session = fly(link)
    check_session(session)
    assert session.counters.stack_used < images["auvhil_fw_qemu.elf"]["sections"][".stack"]
    assert 0 < session.counters.tick_cycles_max and link.plant_rejects == 0
    # float32 on the chip, double in the stub: the same frames, STATE within one resolution
    ours = [r.message for r in StreamDecoder().feed(bytes(link.host_rx))]
    stub = [r.message for r in StreamDecoder().feed(replay_through_the_stub(session))]
    assert [m.NAME for m in ours] == [m.NAME for m in stub]
    state = CODECS_BY_NAME["STATE"]
    for a, b in zip(ours, stub):
        if a.NAME != "STATE":
            assert a == b
            continue
        for f, x, y in zip(state.spec.fields, state.raw_values(a), state.raw_values(b)):
            assert abs(x - y) <= 1, (f.name, a, b)


def test_in_realtime_its_own_clock_drives_the_loop_and_the_handshake(images):
    """The board's clock drives the loop when the first TICK starts realtime (test_c_program.fly_realtime)."""
    with qemu_board(IMAGE) as link:
        fly_realtime(link)


def qemu_children() -> list[int]:
    tasks = Path("/proc/self/task")
    pids = {int(c) for t in tasks.iterdir() for c in (t / "children").read_text().split()}
    return [pid for pid in pids if Path(f"/proc/{pid}/comm").read_text().strip() == "qemu-system-arm"]


def test_in_realtime_the_board_clock_keeps_wall_time_when_qemu_is_held_up_and_every_byte_passes(images):
    """QEMU stopped for 100 ms (as a loaded host deschedules it) misses 100 SysTick periods and
    raises one interrupt: a clock counted from them ran 0.885 us per us under the conformance
    suite's traffic. TIM2's counter follows QEMU's clock, the host's. The host link's bytes include
    the mux chardev's escape and quit command (Ctrl-A x): QEMU must not act on them."""
    with qemu_board(IMAGE) as link:
        (qemu,) = qemu_children()
        link.take("PLANT_HELLO")
        link.plant_send("TICK", board_time_us=0, rx_horizon=0, flags=plant_link.TICK_START_REALTIME)
        first = last = link.take("OUTPUT", timeout_s=5)
        t_first = t_last = time.monotonic()
        link.host_write(b"\x01x\x01c\x01h")
        held = 0
        while time.monotonic() - t_first < 3.0:
            last, t_last = link.take("OUTPUT"), time.monotonic()
            link.plant_send("IMU", meas_time_us=last.board_time_us, roll=0.0, pitch=0.0, yaw=0.1, p=0.0, q=0.0, r=0.0)
            if t_last - t_first > 0.5 * (held + 1) and held < 4:
                os.kill(qemu, signal.SIGSTOP)
                time.sleep(0.1)
                os.kill(qemu, signal.SIGCONT)
                held += 1
        rate = ((last.board_time_us - first.board_time_us) & U32) / 1e6 / (t_last - t_first)
        assert held == 4 and abs(rate - 1) < 0.01, f"{rate:.4f} board us per wall us"


def test_the_qemu_images_idle_line_is_20_ms_not_the_protocols_2_ms(images):
    """FW_EMULATOR's idle-line time (fw_link.c; docs/FIRMWARE.md, "Bytes under QEMU"): QEMU hands
    the image a frame's bytes as its threads are scheduled, up to 15 ms apart measured, so its
    receiver ends a partial frame after 20 ms of silence. A TIME_SYNC_REQ whose halves come 5 ms
    apart is answered; 80 ms apart it is dropped, and the whole one after it is answered."""
    with qemu_board(IMAGE) as link:
        link.take("PLANT_HELLO")
        link.plant_send("TICK", board_time_us=0, rx_horizon=0, flags=plant_link.TICK_START_REALTIME)
        link.take("OUTPUT", timeout_s=5)
        for seq, (t1, pause_s) in enumerate(((1, 0.005), (2, 0.08), (3, None))):
            frame = encode_frame(make("TIME_SYNC_REQ", t1_host_us=t1), seq)
            link.host_write(frame if pause_s is None else frame[:8])
            if pause_s is not None:
                time.sleep(pause_s)
                link.host_write(frame[8:])
            end = time.monotonic() + 0.1
            while time.monotonic() < end:
                link.poll(0.01)
        answered = [r.message.t1_host_us for r in StreamDecoder().feed(bytes(link.host_rx))
                    if r.message.NAME == "TIME_SYNC_RESP"]
        assert answered == [1, 3], answered
