"""CAN frames between two processes, three transports: `python benchmarks/can_transport.py [--cycles N] [--rounds R]`.

Measures the cost per CAN frame of carrying one bus side of the simulated robot's
1 kHz control cycle between a master and a peer, for three transports:

- virtual: hw_bridge.can_bus.CopyingVirtualBus (the project's copy of python-can's
  virtual interface, the sim topology's buses), the peer a thread of this process;
- dreamer_unix: hw_bridge/unix_can.py over Unix SOCK_SEQPACKET sockets, the peer a
  separate process hosting the channel, the master its client;
- socketcand: python-can's socketcand client (TCP on 127.0.0.1, ASCII frames) against
  a minimal socketcand rawmode server written here, in a separate process; with
  tcp_tune=True (TCP_NODELAY, TCP_QUICKACK) and tcp_tune=False. It carries classical
  frames only: the FD and bit-rate-switch flags are lost (the output says whether
  they arrived).

One cycle: the master sends 16 frames (13 four-byte CAN FD frames with bit-rate
switch, then 3 zero-byte classical SYNCs at COB-ID 0x080); the peer, once it has all
16, replies with 27 (24 drive TPDOs of 4 or 8 bytes, 3 IMU frames of 6-8 bytes, CAN FD
with bit-rate switch); the master receives all 27. The frames are built once and sent
again each cycle: only the transport is measured, not making frames.

Read, per transport: the master's CPU per cycle (time.thread_time of the master's
thread around its 16 sends and 27 receives; median, p99), the wall time of the cycle
(the round trip, the peer's work and the scheduling included), the master's CPU per
frame (its CPU per cycle / 43: the figure to compare), the peer's CPU per cycle (its
thread's, sent back at the end; for socketcand that of the Python server here, not
of the real socketcand daemon, which is C) and both sides' CPU per frame. For
virtual, the peer shares the master's process and GIL (the wall time holds both
threads' work), and a frame costs its sender (the copy onto the other bus's queue)
far more than its receiver: the master's figure holds its 16 sends' copies, the
peer's its 27; between processes, the receiver also pays (a recv, a can.Message).

socketcand with tcp_tune=False: the client's Nagle algorithm holds its small writes
back for the server's delayed ACK (~40 ms a cycle): its wall time is that stall, not CPU;
it gets fewer measured cycles (said so). python-can's client warns of every TCP read
that ends mid-message, a normal event on a stream: counted, not printed.

These VMs run in fast and slow phases (other tenants): the transports run
interleaved, in R rounds of N/R measured cycles each (after a short warm-up per
round); every round is printed so that a phase shows as one round differing from the
others, then all rounds pooled. Trust a ratio that holds in each round.
"""

from __future__ import annotations

import argparse
import logging
import multiprocessing as mp
import os
import shutil
import socket
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from multiprocessing.connection import Connection

import can
import numpy as np

SYNC_ID = 0x080
STOP_ID = 0x7FF  # a classical frame that tells the peer the benchmark is over
UNIX_CHANNEL = "bench"
SOCKETCAND_CHANNEL = "can0"
WARMUP_CYCLES = 100
WARMUP_MAX_S = 1.0  # a slow transport's warm-up stops after this long
SLOW_ROUND_S = 3.0  # a transport whose warm-up says its round would take longer gets fewer measured cycles
RECV_TIMEOUT_S = 2.0


def master_frames() -> list[can.Message]:
    """The master's 16 frames of a cycle: 13 RPDOs (4 bytes, FD, BRS), then 3 SYNCs (0 bytes, classical)."""
    rpdos = [
        can.Message(arbitration_id=0x201 + i, data=bytes([i, 0, 0xC8, 0]), is_extended_id=False, is_fd=True)
        for i in range(13)
    ]
    for m in rpdos:
        m.bitrate_switch = True
    syncs = [can.Message(arbitration_id=SYNC_ID, data=b"", is_extended_id=False) for _ in range(3)]
    return rpdos + syncs


def peer_frames() -> list[can.Message]:
    """The peer's 27 frames of a cycle: 12 drives' TPDO1 (8 bytes) and TPDO2 (4 bytes), 3 IMU frames (8, 6, 8 bytes);
    all FD with BRS."""
    frames = []
    for node in range(1, 13):
        frames.append(can.Message(arbitration_id=0x180 + node, data=bytes(range(node, node + 8))))
        frames.append(can.Message(arbitration_id=0x280 + node, data=bytes(range(node, node + 4))))
    for cob_id, size in ((0x18D, 8), (0x28D, 6), (0x38D, 8)):
        frames.append(can.Message(arbitration_id=cob_id, data=bytes(range(size))))
    for m in frames:
        m.is_extended_id = False
        m.is_fd = True
        m.bitrate_switch = True
    return frames


MASTER_FRAMES = master_frames()
PEER_FRAMES = peer_frames()
FRAMES_PER_CYCLE = len(MASTER_FRAMES) + len(PEER_FRAMES)
STOP = can.Message(arbitration_id=STOP_ID, data=b"", is_extended_id=False)


# -- the peers ------------------------------------------------------------------------------------------
def serve(bus: can.BusABC) -> list[float]:
    """The peer's side over a python-can bus: per cycle, receive the master's 16 frames, send the 27 replies.
    Returns the thread's CPU per cycle (from the end of one cycle's replies to the end of the next's)."""
    cpu: list[float] = []
    last = time.thread_time()
    while True:
        for _ in MASTER_FRAMES:
            msg = bus.recv(RECV_TIMEOUT_S * 10)
            if msg is None or msg.arbitration_id == STOP_ID:
                return cpu
        for m in PEER_FRAMES:
            bus.send(m)
        now = time.thread_time()
        cpu.append(now - last)
        last = now


def unix_peer(conn: Connection) -> None:
    """The dreamer_unix peer process: hosts the channel, says so, serves, sends back its CPU per cycle."""
    from hw_bridge.unix_can import UnixCanBus

    with UnixCanBus(UNIX_CHANNEL, host=True) as bus:
        conn.send("ready")
        cpu = serve(bus)
    conn.send(cpu)


def ascii_messages(sock: socket.socket) -> Iterator[bytes]:
    """socketcand's messages on a stream, `< ... >` each (without the brackets); ends when the peer closes."""
    buffer = b""
    while True:
        data = sock.recv(65536)
        if not data:
            return
        buffer += data
        while True:
            end = buffer.find(b">")
            if end < 0:
                break
            start = buffer.find(b"<")
            yield buffer[start + 1 : end].strip()
            buffer = buffer[end + 1 :]


def socketcand_frame(msg: can.Message) -> bytes:
    """A frame as socketcand's rawmode sends it: `< frame ID SECONDS.USECONDS HEXDATA >` (ID: 3 hex digits standard,
    8 extended; the data as one hex string, as python-can's client parses it)."""
    can_id = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    return f"< frame {can_id} {time.time():.6f} {msg.data.hex().upper()} >".encode("ascii")


def socketcand_peer(conn: Connection) -> None:
    """A minimal socketcand in rawmode on 127.0.0.1 (one client, one channel): the handshake, then per cycle the
    master's 16 `< send ... >` frames in, the 27 replies out, one write each as socketcand writes them (TCP_NODELAY
    on this side, so only the client's tcp_tune differs). Sends back its CPU per cycle."""
    with socket.create_server(("127.0.0.1", 0)) as listener:
        conn.send(listener.getsockname()[1])
        sock, _ = listener.accept()
    with sock:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.sendall(b"< hi >")
        messages = ascii_messages(sock)
        opened = next(messages).split()
        if opened[:1] != [b"open"]:
            raise RuntimeError(f"socketcand peer: expected '< open CHANNEL >', got {opened!r}")
        sock.sendall(b"< ok >")
        if next(messages) != b"rawmode":
            raise RuntimeError("socketcand peer: expected '< rawmode >'")
        sock.sendall(b"< ok >")
        cpu: list[float] = []
        last, received = time.thread_time(), 0
        for message in messages:
            fields = message.split()  # send ID DLC BYTE...
            if fields[0] != b"send":
                raise RuntimeError(f"socketcand peer: expected '< send ... >', got {message!r}")
            if int(fields[1], 16) == STOP_ID:
                break
            bytes(int(b, 16) for b in fields[3:])  # the data, parsed as a server would
            received += 1
            if received == len(MASTER_FRAMES):
                for m in PEER_FRAMES:
                    sock.sendall(socketcand_frame(m))
                received = 0
                now = time.thread_time()
                cpu.append(now - last)
                last = now
    conn.send(cpu)


# -- the transports, master side --------------------------------------------------------------------------
@dataclass
class Transport:
    """One candidate: its master bus, how to get the peer's CPU figures at the end, and what was measured."""

    name: str
    label: str
    bus: can.BusABC
    finish: Callable[[], list[float]]  # after the stop frame: the peer's CPU per cycle, every cycle it served
    cpu_s: list[list[float]] = field(default_factory=list)  # per round: the master's CPU per measured cycle
    wall_s: list[list[float]] = field(default_factory=list)
    measured: list[bool] = field(default_factory=list)  # per cycle served, in order: measured (not warm-up)
    peer_cpu_s: list[list[float]] = field(default_factory=list)
    flags_kept: str = "?"
    capped: bool = False  # fewer cycles than asked: the transport's cycle took too long


def open_virtual() -> Transport:
    from hw_bridge.can_bus import CopyingVirtualBus

    master = CopyingVirtualBus(channel="bench_transport")
    peer = CopyingVirtualBus(channel="bench_transport")
    result: list[list[float]] = []
    thread = threading.Thread(target=lambda: result.append(serve(peer)), name="virtual-peer", daemon=True)
    thread.start()

    def finish() -> list[float]:
        thread.join(RECV_TIMEOUT_S)
        peer.shutdown()
        return result[0] if result else []

    return Transport("virtual", "hw_bridge CopyingVirtualBus, peer thread", master, finish)


def spawn(target: Callable[[Connection], None]) -> tuple[mp.process.BaseProcess, Connection]:
    ours, theirs = mp.Pipe()
    process = mp.get_context("spawn").Process(target=target, args=(theirs,), daemon=True)
    process.start()
    theirs.close()
    return process, ours


def process_finish(process: mp.process.BaseProcess, conn: Connection) -> Callable[[], list[float]]:
    def finish() -> list[float]:
        cpu = conn.recv() if conn.poll(RECV_TIMEOUT_S * 5) else []
        process.join(RECV_TIMEOUT_S)
        if process.is_alive():
            process.terminate()
        conn.close()
        return cpu

    return finish


def open_unix() -> Transport:
    process, conn = spawn(unix_peer)
    if not conn.poll(30.0) or conn.recv() != "ready":
        raise RuntimeError("dreamer_unix peer did not start")
    bus = can.Bus(interface="dreamer_unix", channel=UNIX_CHANNEL)
    return Transport("dreamer_unix", "hw_bridge/unix_can.py, peer process hosts", bus, process_finish(process, conn))


def open_socketcand(tcp_tune: bool) -> Transport:
    process, conn = spawn(socketcand_peer)
    if not conn.poll(30.0):
        raise RuntimeError("socketcand peer did not start")
    port = conn.recv()
    bus = can.Bus(interface="socketcand", channel=SOCKETCAND_CHANNEL, host="127.0.0.1", port=port, tcp_tune=tcp_tune)
    name = f"socketcand tune={'on' if tcp_tune else 'off'}"
    return Transport(name, f"python-can client, tcp_tune={tcp_tune}, peer process", bus, process_finish(process, conn))


# -- measuring -------------------------------------------------------------------------------------------
def cycle(bus: can.BusABC) -> tuple[float, float, list[can.Message]]:
    """One cycle from the master's side: its thread's CPU and the wall time, and the frames it received."""
    cpu0, wall0 = time.thread_time(), time.perf_counter()
    for m in MASTER_FRAMES:
        bus.send(m)
    got = []
    for _ in PEER_FRAMES:
        msg = bus.recv(RECV_TIMEOUT_S)
        if msg is None:
            raise RuntimeError(f"{bus.channel_info}: the peer's frames stopped after {len(got)} of {len(PEER_FRAMES)}")
        got.append(msg)
    return time.thread_time() - cpu0, time.perf_counter() - wall0, got


def flags_kept(got: list[can.Message]) -> str:
    """Whether the peer's frames arrived as sent: ids, data, FD and BRS flags."""
    same = [(m.arbitration_id, bytes(m.data)) for m in got] == [(m.arbitration_id, bytes(m.data)) for m in PEER_FRAMES]
    fd = all(m.is_fd and m.bitrate_switch for m in got)
    return ("ids and data kept" if same else "ids or data CHANGED") + (
        ", FD+BRS kept" if fd else ", FD+BRS LOST (classical frames)"
    )


def run_round(t: Transport, cycles: int) -> None:
    warm_wall: list[float] = []
    while len(warm_wall) < WARMUP_CYCLES and sum(warm_wall) < WARMUP_MAX_S:
        _cpu, wall, got = cycle(t.bus)
        warm_wall.append(wall)
        t.measured.append(False)
    t.flags_kept = flags_kept(got)
    fitting = max(20, int(SLOW_ROUND_S / float(np.median(warm_wall))))
    if fitting < cycles:
        t.capped = True
        cycles = fitting
    cpu_s, wall_s = np.empty(cycles), np.empty(cycles)
    for i in range(cycles):
        cpu_s[i], wall_s[i], _got = cycle(t.bus)
    t.measured.extend([True] * cycles)
    t.cpu_s.append(list(cpu_s))
    t.wall_s.append(list(wall_s))


def close(t: Transport, rounds: int) -> None:
    """Stop the peer, take its CPU per cycle, split it into the rounds' measured cycles."""
    t.bus.send(STOP)
    peer = t.finish()
    t.bus.shutdown()
    if len(peer) != len(t.measured):
        return  # the peer's figures do not line up with the cycles: not reported
    measured = [c for c, m in zip(peer, t.measured, strict=True) if m]
    start = 0
    for r in range(rounds):
        n = len(t.cpu_s[r])
        t.peer_cpu_s.append(measured[start : start + n])
        start += n


def us(values: list[float]) -> tuple[float, float]:
    p50, p99 = np.percentile(np.asarray(values) * 1e6, [50, 99])
    return float(p50), float(p99)


def line(t: Transport, cpu_s: list[float], wall_s: list[float], peer_s: list[float]) -> str:
    c50, c99 = us(cpu_s)
    w50, w99 = us(wall_s)
    if peer_s:
        p50, p99 = us(peer_s)
        peer = f"peer CPU median {p50:4.0f} p99 {p99:4.0f} us  both {(c50 + p50) / FRAMES_PER_CYCLE:4.1f} us/frame"
    else:
        peer = "peer CPU n/a"
    return (
        f"  {t.name:<19} {len(cpu_s):5d} cycles  master CPU median {c50:4.0f} p99 {c99:4.0f} us  "
        f"wall median {w50:5.0f} p99 {w99:5.0f} us  master {c50 / FRAMES_PER_CYCLE:4.1f} us/frame  {peer}"
    )


class Counter(logging.Handler):
    """Counts the records it gets (python-can's socketcand client warns of every read that ends mid-message)."""

    def __init__(self) -> None:
        super().__init__()
        self.count = 0

    def emit(self, record: logging.LogRecord) -> None:
        self.count += 1


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=5000, help="measured cycles per transport, over all rounds")
    parser.add_argument("--rounds", type=int, default=3, help="rounds, each running every transport in turn")
    args = parser.parse_args()
    per_round = max(1, args.cycles // args.rounds)
    folder = tempfile.mkdtemp(prefix="dcb", dir="/tmp")  # short: a Unix socket's path has at most 107 bytes
    os.environ["DREAMER_CAN_DIR"] = folder
    transports: list[Transport] = []
    split_reads = Counter()
    client_log = logging.getLogger("can.interfaces.socketcand.socketcand")
    client_log.addHandler(split_reads)
    client_log.propagate = False
    try:
        transports.append(open_virtual())
        transports.append(open_unix())
        for tune in (True, False):
            try:
                transports.append(open_socketcand(tune))
            except (can.CanError, OSError, RuntimeError) as exc:
                print(f"socketcand tcp_tune={tune}: could not open ({exc}); left out")
        print(
            f"{len(MASTER_FRAMES)} frames master -> peer, {len(PEER_FRAMES)} peer -> master per cycle "
            f"({FRAMES_PER_CYCLE}); warm-up {WARMUP_CYCLES} cycles per transport per round; times per cycle"
        )
        for t in transports:
            print(f"  {t.name:<19} {t.label}")
        for _round in range(args.rounds):
            for t in transports:
                run_round(t, per_round)
        for t in transports:
            close(t, args.rounds)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    for r in range(args.rounds):
        print(f"round {r + 1} of {args.rounds}:")
        for t in transports:
            print(line(t, t.cpu_s[r], t.wall_s[r], t.peer_cpu_s[r] if t.peer_cpu_s else []))
    print("all rounds pooled:")
    for t in transports:
        peer = [c for per in t.peer_cpu_s for c in per]
        print(line(t, [c for per in t.cpu_s for c in per], [w for per in t.wall_s for w in per], peer))
    print("frames as received by the master:")
    for t in transports:
        print(f"  {t.name:<19} {t.flags_kept}")
    for t in transports:
        if t.capped:
            print(f"{t.name}: its cycle took too long for {per_round} cycles a round; measured fewer (see the counts)")
    if split_reads.count:
        print(f"socketcand client: {split_reads.count} warnings (a TCP read ended mid-message): counted, not shown")
    cost = {t.name: float(np.median([c for per in t.cpu_s for c in per])) for t in transports}
    ranked = sorted(cost, key=cost.get)
    best = ranked[0]
    per_frame = {n: 1e6 * c / FRAMES_PER_CYCLE for n, c in cost.items()}
    others = ", ".join(f"{cost[n] / cost[best]:.1f}x less than {n} ({per_frame[n]:.1f})" for n in ranked[1:])
    crossing = [n for n in ranked if n != "virtual"]  # virtual carries frames within one process only
    between = ""
    if best == "virtual" and len(crossing) > 1:
        between = (
            f"; between processes {crossing[0]}, {cost[crossing[1]] / cost[crossing[0]]:.1f}x less than {crossing[1]}"
        )
    print(
        f"verdict: {best} is cheapest for the master, {per_frame[best]:.1f} us CPU per frame (median, pooled): "
        f"{others}{between}"
    )


if __name__ == "__main__":
    main()
