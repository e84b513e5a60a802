"""Round-trip latency and throughput of every link backend, each against a peer measured in the
same run.

    python -m bench.transport [--round-trips N] [--json OUT]

For each backend this process holds one end and a child process echoes on the other, as the
emulator and the host do:

  pty        PtyByteLink here, SerialByteLink (pyserial) in the child  vs  bare os.read/os.write
             on a raw pty in both processes (the floor any serial transport pays);
  can-pty    the emulated slcan adapter here, python-can's slcan interface in the child through
             PythonCanLink  vs  the same with a plain python-can bus in the child (what our
             wrapper costs) and the bare pty (what the ASCII slcan protocol costs);
  udp_multicast  PythonCanLink on both sides  vs  plain python-can buses on both sides, run
             inside a private network namespace (unshare -n) with a multicast route on lo;
             skipped where unshare is not available;
  memory     in one process, single-threaded, the other side run by the starved hook  vs  bare
             bytearrays for bytes and python-can's virtual bus for frames.

Latency: one 39-byte write (a STATE frame) or one 8-byte CAN frame out and its echo back, timed
with perf_counter; p50/p99/max over --round-trips. Throughput: the echo pipelined with a bounded
window (8 KiB or 32 frames in flight), echoed bytes or frames per second, the median of three
runs. The machine is shared:
quote the ratios to the peers, which ran in the same minute, rather than the absolute numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from bench.machine import machine_info
from bench.output import json_out, write_json

ROOT = Path(__file__).resolve().parent.parent
STATE_FRAME = bytes(range(39))
CAN_DATA = bytes(range(8))
BYTE_WINDOW, BYTE_CHUNK, BYTE_TOTAL = 8192, 1024, 1 << 18
FRAME_WINDOW, FRAME_TOTAL = 32, 2000
THROUGHPUT_REPEATS = 3
BOUND_S = 20.0  # a stalled echo fails the run instead of hanging it
NETNS_SETUP = "ip link set lo up && ip route add 224.0.0.0/4 dev lo"
GROUP = "239.74.163.2"


def quantiles_us(samples: list[float]) -> dict:
    values = np.asarray(samples) * 1e6
    return {"n": len(values), "p50": float(np.percentile(values, 50)), "p99": float(np.percentile(values, 99)),
            "max": float(values.max())}


class Child:
    """A child process of this run: the echo peer, or one of the raw echo loops below."""

    def __init__(self, argv: list[str]) -> None:
        self.proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        self.ready = self._line()

    def _line(self) -> dict:
        fd = self.proc.stdout.fileno()
        data = b""
        while not data.endswith(b"\n"):
            if not select.select([fd], [], [], BOUND_S)[0]:
                raise RuntimeError(f"{self.proc.args}: not ready within {BOUND_S} s")
            chunk = os.read(fd, 1)
            if not chunk:
                raise RuntimeError(f"{self.proc.args} exited: {self.proc.stderr.read().decode()[-2000:]}")
            data += chunk
        return json.loads(data)

    def close(self) -> None:
        self.proc.kill()
        self.proc.wait(BOUND_S)
        self.proc.stdout.close()
        self.proc.stderr.close()


def echo_peer(*args: str) -> Child:
    return Child([sys.executable, "-m", "transport.echo", *args, "--idle-timeout", "60"])


def raw_child(*args: str) -> Child:
    return Child([sys.executable, "-m", "bench.transport", *args])


# -- what is timed: one round trip, and a pipelined echo ------------------------------------

def round_trips(send: Callable[[], None], await_echo: Callable[[], None], n: int) -> list[float]:
    for _ in range(max(10, n // 20)):  # warm up: caches, first-use allocations
        send()
        await_echo()
    samples = []
    for _ in range(n):
        started = time.perf_counter()
        send()
        await_echo()
        samples.append(time.perf_counter() - started)
    return samples


def pipelined(send_unit: Callable[[], int], receive: Callable[[], int], total: int, window: int) -> dict:
    """send_unit() sends and returns how many units it sent; receive() waits for at least one
    unit back and returns how many came. The median rate of THROUGHPUT_REPEATS runs."""
    rates = []
    for _ in range(THROUGHPUT_REPEATS):
        sent = received = 0
        started = time.perf_counter()
        while received < total:
            while sent < total and sent - received < window:
                sent += send_unit()
            received += receive()
        rates.append(received / (time.perf_counter() - started))
    return {"units": received, "per_s": float(np.median(rates)), "runs_per_s": rates}


class ByteEnd:
    """Timing helpers over a write(bytes) / read() -> bytes pair of callables."""

    def __init__(self, write: Callable[[bytes], None], read: Callable[[], bytes]) -> None:
        self.write, self.read = write, read

    def read_exactly(self, n: int) -> None:
        got = 0
        while got < n:
            chunk = self.read()
            if not chunk:
                raise RuntimeError(f"echo stalled after {got} of {n} bytes")
            got += len(chunk)

    def measure(self, n: int) -> dict:
        latency = round_trips(lambda: self.write(STATE_FRAME), lambda: self.read_exactly(len(STATE_FRAME)), n)
        chunk = bytes(BYTE_CHUNK)

        def send_chunk() -> int:
            self.write(chunk)
            return len(chunk)

        def receive() -> int:
            data = self.read()
            if not data:
                raise RuntimeError("echo stalled")
            return len(data)

        throughput = pipelined(send_chunk, receive, BYTE_TOTAL, BYTE_WINDOW)
        return {"rtt_us": quantiles_us(latency), "echo_bytes_per_s": throughput["per_s"],
                "echo_bytes_per_s_runs": throughput["runs_per_s"], "echoed_bytes_per_run": throughput["units"]}


class FrameEnd:
    def __init__(self, send: Callable[[], None], recv: Callable[[], bool]) -> None:
        """recv() waits for the echo of one frame (True) or gives up after BOUND_S (False)."""
        self.send, self.recv = send, recv

    def await_echo(self) -> None:
        if not self.recv():
            raise RuntimeError("CAN echo stalled")

    def measure(self, n: int) -> dict:
        latency = round_trips(self.send, self.await_echo, n)

        def send_one() -> int:
            self.send()
            return 1

        def receive() -> int:
            self.await_echo()
            return 1

        throughput = pipelined(send_one, receive, FRAME_TOTAL, FRAME_WINDOW)
        return {"rtt_us": quantiles_us(latency), "echo_frames_per_s": throughput["per_s"],
                "echo_frames_per_s_runs": throughput["runs_per_s"], "echoed_frames_per_run": throughput["units"]}


def link_bytes(link) -> ByteEnd:
    return ByteEnd(link.write, lambda: link.read(BOUND_S))


def link_frames(link, arbitration_id: int = 0x100) -> FrameEnd:
    return FrameEnd(lambda: link.send(arbitration_id, CAN_DATA), lambda: link.recv(BOUND_S) is not None)


def ratio(ours: dict, peer: dict) -> dict:
    rate = "echo_bytes_per_s" if "echo_bytes_per_s" in ours else "echo_frames_per_s"
    return {"rtt_p50": ours["rtt_us"]["p50"] / peer["rtt_us"]["p50"],
            "rtt_p99": ours["rtt_us"]["p99"] / peer["rtt_us"]["p99"],
            "throughput": ours[rate] / peer[rate]}


# -- the backends -----------------------------------------------------------------------------

def bench_raw_pty(n: int) -> dict:
    from transport.pty_link import make_raw

    master, slave = os.openpty()
    make_raw(slave)
    path = os.ttyname(slave)
    child = raw_child("--echo-raw-pty", path)
    os.close(slave)
    try:
        def read() -> bytes:
            if not select.select([master], [], [], BOUND_S)[0]:
                return b""
            return os.read(master, 4096)

        def write(data: bytes) -> None:
            view = memoryview(data)
            while view:
                view = view[os.write(master, view):]

        return ByteEnd(write, read).measure(n)
    finally:
        child.close()
        os.close(master)


def bench_pty(n: int) -> dict:
    from transport.pty_link import PtyByteLink

    with PtyByteLink() as link:
        child = echo_peer(f"serial:{link.slave_path}", "--role", "host", "--first", "00")
        try:
            assert link.read(BOUND_S) == b"\x00"
            return link_bytes(link).measure(n)
        finally:
            child.close()


def bench_can_pty(n: int, plain_python_can: bool) -> dict:
    from transport.slcan_adapter import SlcanPtyAdapter

    with SlcanPtyAdapter(500_000) as adapter:
        if plain_python_can:
            child = raw_child("--echo-raw-can", "slcan", adapter.slave_path)
        else:
            child = echo_peer(adapter.peer_spec, "--role", "host")
        try:
            if not adapter.wait_for_peer(BOUND_S):
                raise RuntimeError("the slcan host never opened the channel")
            reply_id = 0x101 if plain_python_can else 0x100
            return FrameEnd(lambda: adapter.send(0x100, CAN_DATA),
                            lambda: _recv_id(adapter, reply_id)).measure(n)
        finally:
            child.close()


def _recv_id(link, arbitration_id: int) -> bool:
    frame = link.recv(BOUND_S)
    return frame is not None and frame.arbitration_id == arbitration_id


def bench_memory(n: int) -> dict:
    from transport import memory_byte_pair, memory_frame_pair

    host, board = memory_byte_pair()
    host.on_starved = lambda: board.write(board.read(0))
    ours_bytes = link_bytes(host).measure(n)
    host_inbox, board_inbox = bytearray(), bytearray()

    def bare_write(data: bytes) -> None:
        board_inbox.extend(data)

    def bare_read() -> bytes:
        if not host_inbox:  # the "hook": the other side echoes
            host_inbox.extend(board_inbox)
            board_inbox.clear()
        data = bytes(host_inbox[:4096])
        del host_inbox[:4096]
        return data

    peer_bytes = ByteEnd(bare_write, bare_read).measure(n)
    frame_host, frame_board = memory_frame_pair()

    def echo_frame() -> None:
        frame = frame_board.recv(0)
        frame_board.send(frame.arbitration_id, frame.data)

    frame_host.on_starved = echo_frame
    ours_frames = link_frames(frame_host).measure(n)
    peer_frames = _python_can_virtual(n)
    return {"bytes": {"ours": ours_bytes, "peer": peer_bytes, "peer_is": "bare bytearrays, same loop",
                      "ratio": ratio(ours_bytes, peer_bytes)},
            "frames": {"ours": ours_frames, "peer": peer_frames,
                       "peer_is": "two python-can virtual buses in this process, the second echoing",
                       "ratio": ratio(ours_frames, peer_frames)}}


def _python_can_virtual(n: int) -> dict:
    import can

    a = can.Bus(interface="virtual", channel="bench-transport")
    b = can.Bus(interface="virtual", channel="bench-transport")
    message = can.Message(arbitration_id=0x100, data=CAN_DATA, is_extended_id=False)

    def receive() -> bool:
        if a.recv(0) is not None:
            return True
        b.send(b.recv(BOUND_S))  # the other side's turn, as the hook does
        return a.recv(BOUND_S) is not None

    try:
        return FrameEnd(lambda: a.send(message), receive).measure(n)
    finally:
        a.shutdown()
        b.shutdown()


def bench_udp_multicast_inner(n: int) -> dict:
    """Inside the private namespace: ours against plain python-can, both sides."""
    import can

    from transport.can_link import PythonCanLink

    spec = f"can:udp_multicast:{GROUP}"
    with PythonCanLink("udp_multicast", GROUP) as link:
        child = echo_peer(spec)
        try:
            ours = link_frames(link).measure(n)
        finally:
            child.close()
    bus = can.Bus(interface="udp_multicast", channel=GROUP, fd=False)
    child = raw_child("--echo-raw-can", "udp_multicast", GROUP)
    message = can.Message(arbitration_id=0x100, data=CAN_DATA, is_extended_id=False)

    def receive() -> bool:  # a plain bus hears its own frames: skip them by identifier
        deadline = time.monotonic() + BOUND_S
        while time.monotonic() < deadline:
            got = bus.recv(BOUND_S)
            if got is not None and got.arbitration_id == 0x101:
                return True
        return False

    try:
        peer = FrameEnd(lambda: bus.send(message), receive).measure(n)
    finally:
        child.close()
        bus.shutdown()
    return {"ours": ours, "peer": peer, "peer_is": "plain python-can udp_multicast buses, both sides",
            "ratio": ratio(ours, peer)}


def bench_udp_multicast(n: int) -> dict:
    import shutil

    if shutil.which("unshare") is None:
        return {"skipped": "needs unshare(1) for a private network namespace"}
    script = f'{NETNS_SETUP} && exec "$@"'
    result = subprocess.run(["unshare", "-n", "sh", "-c", script, "netns", sys.executable, "-m", "bench.transport",
                             "--inner-udp", "--round-trips", str(n)], cwd=ROOT, capture_output=True, text=True,
                            timeout=600)
    if result.returncode != 0:
        return {"skipped": f"the namespace run failed: {result.stderr.strip()[-500:]}"}
    return json.loads(result.stdout.strip().splitlines()[-1])


# -- the raw echo loops the children run ----------------------------------------------------

def echo_raw_pty(path: str) -> None:
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
    print(json.dumps({"ready": path}), flush=True)
    while True:
        data = os.read(fd, 4096)
        if not data:
            return
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]


def echo_raw_can(interface: str, channel: str) -> None:
    """A plain python-can node: answers each frame with id 0x100 on id 0x101."""
    import can

    options = {"sleep_after_open": 0, "bitrate": 500_000} if interface == "slcan" else {"fd": False}
    bus = can.Bus(interface=interface, channel=channel, **options)
    print(json.dumps({"ready": channel}), flush=True)
    while True:
        message = bus.recv(60)
        if message is None:
            return
        if message.arbitration_id == 0x100:
            bus.send(can.Message(arbitration_id=0x101, data=message.data, is_extended_id=False))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.transport", description=__doc__.split("\n\n")[0])
    parser.add_argument("--round-trips", type=int, default=1000, metavar="N")
    parser.add_argument("--json", type=json_out, metavar="OUT")
    parser.add_argument("--echo-raw-pty", metavar="PATH", help=argparse.SUPPRESS)
    parser.add_argument("--echo-raw-can", nargs=2, metavar=("INTERFACE", "CHANNEL"), help=argparse.SUPPRESS)
    parser.add_argument("--inner-udp", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.echo_raw_pty:
        echo_raw_pty(args.echo_raw_pty)
        return 0
    if args.echo_raw_can:
        echo_raw_can(*args.echo_raw_can)
        return 0
    if args.inner_udp:
        print(json.dumps(bench_udp_multicast_inner(args.round_trips)))
        return 0
    n = args.round_trips
    started = time.perf_counter()
    raw_pty = bench_raw_pty(n)
    pty = bench_pty(n)
    can_pty = bench_can_pty(n, plain_python_can=False)
    can_pty_plain = bench_can_pty(n, plain_python_can=True)
    results = {
        "machine": machine_info(),
        "config": {"round_trips": n, "state_frame_bytes": len(STATE_FRAME), "can_data_bytes": len(CAN_DATA),
                   "byte_window": BYTE_WINDOW, "byte_chunk": BYTE_CHUNK, "byte_total": BYTE_TOTAL,
                   "frame_window": FRAME_WINDOW, "frame_total": FRAME_TOTAL},
        "pty": {"ours": pty, "peer": raw_pty, "peer_is": "bare os.read/os.write on a raw pty, both processes",
                "ratio": ratio(pty, raw_pty)},
        "can_pty": {"ours": can_pty, "peer": can_pty_plain,
                    "peer_is": "the same adapter, a plain python-can slcan bus in the child",
                    "ratio": ratio(can_pty, can_pty_plain),
                    "rtt_p50_over_bare_pty": can_pty["rtt_us"]["p50"] / raw_pty["rtt_us"]["p50"]},
        "udp_multicast": bench_udp_multicast(n),
        "memory": bench_memory(n),
    }
    results["seconds"] = time.perf_counter() - started
    _print_summary(results)
    write_json(args.json, results)
    return 0


def _print_summary(results: dict) -> None:
    rows = [("pty", results["pty"]), ("can-pty (slcan)", results["can_pty"]),
            ("udp_multicast", results["udp_multicast"]), ("memory bytes", results["memory"]["bytes"]),
            ("memory frames", results["memory"]["frames"])]
    print(f"{'backend':18} {'ours p50/p99 us':>18} {'peer p50/p99 us':>18} {'ours/peer thr':>14}")
    for name, row in rows:
        if "skipped" in row:
            print(f"{name:18} skipped: {row['skipped']}")
            continue
        o, p = row["ours"]["rtt_us"], row["peer"]["rtt_us"]
        print(f"{name:18} {o['p50']:8.1f}/{o['p99']:8.1f} {p['p50']:8.1f}/{p['p99']:8.1f} "
              f"{row['ratio']['throughput']:14.2f}")
    print(f"total {results['seconds']:.1f} s")


if __name__ == "__main__":
    raise SystemExit(main())
