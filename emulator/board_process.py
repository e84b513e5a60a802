"""A board on the other side of its plant link: the C firmware's POSIX program (`auvhil-fw`), its
STM32F405 image under QEMU, or a real STM32F4 on two serial lines (docs/FIRMWARE.md, "Driving the
board from the emulator"). Each is started (or opened) by a context manager that yields a
`BoardLink`: the plant link's messages both ways, and the host link's path, which the host opens
as it would a real board's. The emulator (emulator/external_board.py), the C firmware's tests and
bench/fw_cycles.py drive boards through this module.

    with posix_board(Path("build/fw/host/auvhil-fw")) as (proc, link):
        link.take("PLANT_HELLO"); link.plant_send("TICK", board_time_us=0, rx_horizon=0, flags=0)

`attach_host=True` (the tests, the cycle benchmark) also opens the host link here and collects
what the board sends on it (`host_rx`), so a scripted host can talk to the board through
`host_write`; the emulator leaves the host link to the host.

Every wait has a wall-clock deadline: a silent board fails with what was expected, and a plant
link that closes (the program or QEMU died, a cable came out) raises BoardGoneError.
"""

from __future__ import annotations

import errno
import json
import os
import select
import shutil
import socket
import subprocess
import tempfile
import time
import tty
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from protocol import plant_link

WAIT_S = 5.0
QEMU = "qemu-system-arm"
PTY_PEER_POLL_S = 1.05
"""QEMU's pty backend looks for its peer once a second and reads nothing before it has seen one."""


class BoardGoneError(ConnectionError):
    """The plant link closed: the board's program or QEMU ended, or the line was lost."""


def open_pty_slave(path: str) -> int:
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    tty.setraw(fd)
    return fd


@dataclass
class BoardLink:
    """Both links of a running board: plant messages both ways, and the host link's path (with
    `host_fd`, bytes to and from it for a scripted host)."""

    plant_fd: int
    host_path: str
    host_fd: int | None = None
    host_rx: bytearray = field(default_factory=bytearray)  # every byte the board sent the host (host_fd)
    plant_in: list = field(default_factory=list)  # plant messages not yet taken
    plant_log: list | None = field(default_factory=list)  # every plant message received (None: not kept)

    def __post_init__(self) -> None:
        self._host_pending = bytearray()
        self._plant_out = plant_link.PlantEncoder()
        self._plant_dec = plant_link.PlantDecoder()

    # -- raw I/O
    def host_write(self, data: bytes) -> None:
        """Queue bytes for the host link; they leave as the pty takes them (poll), so a board
        that stops reading (a full receive buffer) never blocks the loop."""
        self._host_pending += data
        self._flush_host()

    def _flush_host(self) -> None:
        while self._host_pending:
            try:
                n = os.write(self.host_fd, self._host_pending)
            except BlockingIOError:
                return
            del self._host_pending[:n]

    def plant_send(self, name: str, timeout_s: float = WAIT_S, **values) -> None:
        data = memoryview(self._plant_out.encode(plant_link.make(name, **values)))
        deadline = time.monotonic() + timeout_s
        while data:
            try:
                n = os.write(self.plant_fd, data)
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise TimeoutError(f"the board did not take {name} within {timeout_s:g} s") from None
                select.select([], [self.plant_fd], [], 0.1)
                continue
            except OSError as err:
                raise BoardGoneError(f"the plant link closed ({err.strerror})") from None
            data = data[n:]

    def poll(self, timeout_s: float = 0.0) -> None:
        readers = [self.plant_fd] if self.host_fd is None else [self.host_fd, self.plant_fd]
        writers = [self.host_fd] if self._host_pending else []
        ready, writable, _ = select.select(readers, writers, [], timeout_s)
        if writable:
            self._flush_host()
        for fd in ready:
            try:
                data = os.read(fd, 65536)
            except BlockingIOError:
                continue
            except OSError as err:
                if fd == self.host_fd:
                    continue
                # EIO: a pty whose other end closed (QEMU exited)
                raise BoardGoneError(f"the plant link closed ({errno.errorcode.get(err.errno, err)})") from None
            if fd == self.host_fd:
                self.host_rx += data
                continue
            if not data:
                raise BoardGoneError("the plant link closed (end of file)")
            got = [r.message for r in self._plant_dec.feed(data)]
            self.plant_in += got
            if self.plant_log is not None:
                self.plant_log += got

    def take(self, name: str, timeout_s: float = WAIT_S):
        """The next plant message called `name` (others before it stay queued)."""
        deadline = time.monotonic() + timeout_s
        while True:
            for k, message in enumerate(self.plant_in):
                if message.NAME == name:
                    return self.plant_in.pop(k)
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no {name} from the board within {timeout_s:g} s "
                                   f"(queued: {[m.NAME for m in self.plant_in]})")
            self.poll(min(left, 0.05))

    def take_all(self, name: str) -> list:
        """Every queued plant message called `name`, in order (others stay queued)."""
        taken = [m for m in self.plant_in if m.NAME == name]
        if taken:
            self.plant_in = [m for m in self.plant_in if m.NAME != name]
        return taken

    def drain_host(self, quiet_s: float = 0.05, timeout_s: float = WAIT_S) -> None:
        """Read the host link until it has been quiet for `quiet_s`."""
        deadline, size = time.monotonic() + timeout_s, -1
        while len(self.host_rx) != size and time.monotonic() < deadline:
            size = len(self.host_rx)
            self.poll(quiet_s)

    def fileno(self) -> int:
        return self.plant_fd

    @property
    def plant_rejects(self) -> int:
        c = self._plant_dec.counters
        return c.bad_crc + c.bad_length + c.unknown_id + c.wrong_version + c.truncated

    def plant_counters(self) -> dict[str, int]:
        """The emulator's receiver of the plant link: frames from the board, rejections by reason,
        and the frames its sequence numbers show lost."""
        return {**vars(self._plant_dec.counters), "seq_lost": self.plant_frames_lost()}

    def plant_frames_lost(self) -> int:
        """Board frames the plant link's sequence numbers show lost (a real serial line's errors;
        a socket or QEMU's pty loses none)."""
        return self._plant_dec.seq.lost


@contextmanager
def posix_board(program: Path, attach_host: bool = True, check_exit: bool = True):
    """The POSIX program with its host link on a pty it creates and its plant link on a socket
    pair: yields (process, BoardLink); closing the plant link ends the program (exit 0 checked,
    unless not `check_exit`: the emulator reports a board that died itself)."""
    if not Path(program).is_file():
        raise FileNotFoundError(f"{program}: not built (make fw-host)")
    parent, child = socket.socketpair()
    proc = subprocess.Popen([str(program), "--host", "pty", "--plant", f"fd:{child.fileno()}"],
                            pass_fds=[child.fileno()], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    child.close()
    host_fd = None
    try:
        host_line = proc.stdout.readline().split()
        if host_line[:1] != ["host"]:
            raise RuntimeError(f"{program} did not start: {proc.stderr.read()}")
        host_fd = open_pty_slave(host_line[1]) if attach_host else None
        parent.setblocking(False)
        yield proc, BoardLink(parent.fileno(), host_line[1], host_fd)
    finally:
        parent.close()
        try:
            code = proc.wait(timeout=5)
            if code != 0 and check_exit:
                raise RuntimeError(f"{program} exited {code}: {proc.stderr.read()}")
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            if host_fd is not None:
                os.close(host_fd)


# ---------------------------------------------------------------- QEMU


def missing_tools() -> str | None:
    """Why the STM32 build or QEMU cannot run here (None: they can)."""
    for tool in ("arm-none-eabi-gcc", QEMU):
        if shutil.which(tool) is None:
            return f"{tool} is not installed (make fw-toolchain installs it from Debian as root)"
    return None


class Qmp:
    def __init__(self, path: Path, timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                self.sock.connect(str(path))
                break
            except (FileNotFoundError, ConnectionRefusedError):
                self.sock.close()
                if time.monotonic() > deadline:
                    raise TimeoutError(f"QEMU's QMP socket {path} did not appear") from None
                time.sleep(0.02)
        self.sock.settimeout(timeout_s)
        self.file = self.sock.makefile("rwb")
        self._read()  # the greeting
        self.execute("qmp_capabilities")

    def _read(self) -> dict:
        while True:
            line = self.file.readline()
            if not line:
                raise ConnectionError("QEMU closed its QMP socket")
            reply = json.loads(line)
            if "event" not in reply:
                return reply

    def execute(self, command: str, **arguments):
        self.file.write(json.dumps({"execute": command, "arguments": arguments}).encode() + b"\n")
        self.file.flush()
        reply = self._read()
        if "error" in reply:
            raise RuntimeError(f"QMP {command}: {reply['error']}")
        return reply["return"]

    def close(self) -> None:
        self.file.close()
        self.sock.close()


def qemu_command(image: Path, qmp_path: Path, icount_shift: int | None) -> list[str]:
    """USART1 and USART2 on ptys, each behind a mux chardev. QEMU's STM32 USART takes one byte at a
    time (its data register): from a bare pty backend the next byte comes only once the guest has
    read the last and QEMU's main loop has turned again, a round trip between its two threads per
    byte; the mux reads ahead into its 32-byte buffer and hands the next byte over in the vCPU
    thread as the guest reads the data register. Measured (9000 bytes of THRUSTER_CMDs into the
    image in realtime, load 0.8): 12.5 kB/s bare, 36 kB/s through the mux, so the conformance
    suite's flood of ten commands a cycle (30 kB/s) no longer backs up for seconds. The mux's
    escape character (Ctrl-A; Ctrl-A x quits QEMU) is moved out of the byte range (-echr 256),
    so every byte passes."""
    command = [QEMU, "-M", "netduinoplus2", "-kernel", str(image), "-display", "none", "-monitor", "none",
               "-S", "-qmp", f"unix:{qmp_path},server=on,wait=off", "-echr", "256",
               "-chardev", "pty,id=host,mux=on", "-serial", "chardev:host",
               "-chardev", "pty,id=plant,mux=on", "-serial", "chardev:plant"]
    if icount_shift is not None:
        command += ["-icount", f"shift={icount_shift},sleep=off"]
    return command


@contextmanager
def qemu_board(image: Path, icount_shift: int | None = None, attach_host: bool = True):
    """The STM32F405 image under qemu-system-arm -M netduinoplus2, started halted, USART1 (host)
    and USART2 (plant) on ptys; resumed once both ptys are open here and QEMU has seen them, so
    no byte is lost. Without `attach_host` the host pty is held open (QEMU then writes to it and
    reads from it) but never read: the host opens the same path."""
    if not Path(image).is_file():
        raise FileNotFoundError(f"{image}: not built (make fw-stm32)")
    with tempfile.TemporaryDirectory(prefix="auvhil-qemu-") as tmp:
        qmp_path = Path(tmp) / "qmp.sock"
        proc = subprocess.Popen(qemu_command(image, qmp_path, icount_shift), stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE)
        fds: list[int] = []
        qmp = None
        try:
            qmp = Qmp(qmp_path)
            # the pty under mux chardev X is labelled X-base
            ptys = {c["label"].removesuffix("-base"): c["filename"].removeprefix("pty:")
                    for c in qmp.execute("query-chardev") if c["filename"].startswith("pty:")}
            fds = [open_pty_slave(ptys["host"]), open_pty_slave(ptys["plant"])]
            # QEMU's pty backend looks for its peer once a second and reads nothing before it has
            # seen one (its writes go out regardless): resume once it has, or the first second
            # of input waits in the pty.
            time.sleep(PTY_PEER_POLL_S)
            qmp.execute("cont")  # both ptys are open and seen: resume
            yield BoardLink(fds[1], ptys["host"], fds[0] if attach_host else None)
        finally:
            if qmp is not None:
                try:
                    qmp.execute("quit")
                except (OSError, RuntimeError, ConnectionError):
                    pass
                qmp.close()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            for fd in fds:
                os.close(fd)


# ---------------------------------------------------------------- a real board


@contextmanager
def serial_board(host_device: str, plant_device: str):
    """A real board: its plant link (USART2) on `plant_device` at PLANT_BAUD, 8N1, raw; its host
    link (USART1) on `host_device`, which the host opens. Nothing is started: reset the board
    once the emulator waits for its PLANT_HELLO (the board image runs realtime by itself 200 ms
    after boot when no TICK came)."""
    import serial  # pyserial: the baud rate and raw mode of a USB-serial adapter

    try:
        port = serial.Serial(plant_device, plant_link.PLANT_BAUD, timeout=0)
    except (serial.SerialException, OSError) as err:
        raise FileNotFoundError(f"{plant_device}: cannot open the plant link ({err})") from None
    try:
        yield BoardLink(port.fileno(), host_device)
    finally:
        port.close()


# ---------------------------------------------------------------- --firmware

ROOT = Path(__file__).resolve().parents[1]
POSIX_PROGRAM = ROOT / "build" / "fw" / "host" / "auvhil-fw"
QEMU_IMAGE = ROOT / "build" / "fw" / "stm32" / "auvhil_fw_qemu.elf"
FIRMWARE_FORMS = "python | c | qemu | serial:HOST_DEV,PLANT_DEV"


class FirmwareSpecError(ValueError):
    pass


@dataclass(frozen=True)
class FirmwareSpec:
    """Which firmware the emulated board runs: `python` (the stub, in process), `c` (the POSIX
    program), `qemu` (the STM32F405 image under QEMU), `serial` (a real board: its host link on
    host_device, its plant link on plant_device)."""

    kind: str
    host_device: str | None = None
    plant_device: str | None = None

    def __str__(self) -> str:
        return f"serial:{self.host_device},{self.plant_device}" if self.kind == "serial" else self.kind

    @property
    def external(self) -> bool:
        return self.kind != "python"


def parse_firmware_spec(text: str) -> FirmwareSpec:
    kind, _, rest = text.partition(":")
    if kind in ("python", "c", "qemu") and not rest and ":" not in text:
        return FirmwareSpec(kind)
    if kind == "serial":
        host, comma, plant = rest.partition(",")
        if comma and host and plant and "," not in plant:
            return FirmwareSpec("serial", host, plant)
        raise FirmwareSpecError(f"--firmware {text!r}: a real board is serial:HOST_DEV,PLANT_DEV (its USART1 "
                                f"and USART2 adapters, e.g. serial:/dev/ttyUSB0,/dev/ttyUSB1)")
    raise FirmwareSpecError(f"--firmware {text!r}: expected one of {FIRMWARE_FORMS}")


@contextmanager
def open_board(spec: FirmwareSpec):
    """The external board of `spec`, started or opened: yields its BoardLink (the host opens
    `link.host_path`), keeping no log of the plant messages (a run can be long). Raises
    FileNotFoundError when its build or device is missing."""
    with _open_board(spec) as link:
        link.plant_log = None
        yield link


@contextmanager
def _open_board(spec: FirmwareSpec):
    if spec.kind == "c":
        with posix_board(POSIX_PROGRAM, attach_host=False, check_exit=False) as (_, link):
            yield link
    elif spec.kind == "qemu":
        why = missing_tools()
        if why:
            raise FileNotFoundError(why)
        with qemu_board(QEMU_IMAGE, attach_host=False) as link:
            yield link
    elif spec.kind == "serial":
        with serial_board(spec.host_device, spec.plant_device) as link:
            yield link
    else:
        raise ValueError(f"{spec}: not an external board")
