"""The dreamer_unix python-can interface: real frames over real Unix sockets between participants of a channel."""

from __future__ import annotations

import os
import select
import socket
import threading
import time

import can
import canopen
import pytest
from can.interfaces.socketcan.socketcan import build_can_frame, dissect_can_frame

from hw_bridge.pdo import DRIVE_EDS
from hw_bridge.unix_can import UnixCanBus, channel_path, decode, encode

CHANNEL = "test_bus"


pytestmark = pytest.mark.usefixtures("can_folder")  # each test its own channels (conftest)


@pytest.fixture
def no_fd_leaks():
    """Fails the test if it leaves file descriptors open (a socket, an epoll)."""
    before = set(os.listdir("/proc/self/fd"))
    yield
    left = [os.readlink(f"/proc/self/fd/{fd}") for fd in set(os.listdir("/proc/self/fd")) - before if _exists(fd)]
    assert not left, f"descriptors left open: {sorted(left)}"


def _exists(fd: str) -> bool:
    return os.path.exists(f"/proc/self/fd/{fd}")


def receive(bus: can.BusABC, timeout_s: float = 1.0) -> can.Message:
    msg = bus.recv(timeout_s)
    assert msg is not None, f"nothing received on {bus.channel_info} within {timeout_s} s"
    return msg


def pump(host: UnixCanBus, seconds: float = 0.05) -> list[can.Message]:
    """The host receives (and so relays) whatever its clients sent within `seconds`."""
    got, deadline = [], time.monotonic() + seconds
    while time.monotonic() < deadline:
        msg = host.recv(0.005)
        if msg is not None:
            got.append(msg)
    return got


FRAMES = (
    can.Message(arbitration_id=0x080, data=b"", is_extended_id=False),
    can.Message(arbitration_id=0x201, data=bytes([0x0F, 0, 0xC8, 0]), is_extended_id=False),
    can.Message(arbitration_id=0x181, data=bytes(range(8)), is_extended_id=False, is_fd=True, bitrate_switch=True),
    can.Message(arbitration_id=0x181, data=bytes(range(64)), is_extended_id=False, is_fd=True),
    can.Message(arbitration_id=0x1ABCDEF, data=b"\x01\x02", is_extended_id=True),
    can.Message(arbitration_id=0x701, is_remote_frame=True, dlc=1, is_extended_id=False),
    can.Message(arbitration_id=0x181, data=b"\x05", is_fd=True, error_state_indicator=True, is_extended_id=False),
)


def same_frame(a: can.Message, b: can.Message) -> bool:
    fields = ("arbitration_id", "is_extended_id", "is_remote_frame", "is_fd", "bitrate_switch", "error_state_indicator")
    return all(getattr(a, f) == getattr(b, f) for f in fields) and bytes(a.data) == bytes(b.data) and a.dlc == b.dlc


@pytest.mark.parametrize("frame", FRAMES, ids=lambda m: f"{m.arbitration_id:X}{'fd' if m.is_fd else ''}{len(m.data)}")
def test_the_codec_makes_and_reads_python_cans_socketcan_layout(frame):
    wire = encode(frame)
    assert wire == build_can_frame(frame)
    got = decode(wire, CHANNEL)
    _, dlc, _, data = dissect_can_frame(wire)
    assert got.dlc == dlc and same_frame(got, frame)
    assert bytes(got.data) == (b"" if frame.is_remote_frame else data)  # a remote frame's Message has no data


@pytest.mark.parametrize("size", [0, 1, 7, 8, 9, 12, 13, 33, 64])
def test_every_payload_size_pads_as_python_can_does(size):
    msg = can.Message(arbitration_id=0x123, data=bytes(range(size)), is_fd=True, is_extended_id=False)
    assert encode(msg) == build_can_frame(msg)
    assert bytes(decode(encode(msg), CHANNEL).data) == dissect_can_frame(build_can_frame(msg))[3]


@pytest.mark.parametrize("frame", FRAMES, ids=lambda m: f"{m.arbitration_id:X}{'fd' if m.is_fd else ''}{len(m.data)}")
def test_every_kind_of_frame_crosses_both_ways_unchanged(frame, no_fd_leaks):
    with UnixCanBus(CHANNEL, host=True) as host, can.Bus(interface="dreamer_unix", channel=CHANNEL) as client:
        client.send(frame)
        got = receive(host)
        assert same_frame(got, frame) and got.is_rx and got.channel == CHANNEL
        host.send(frame)
        assert same_frame(receive(client), frame)


def test_a_frame_reaches_every_other_participant_once_in_order(no_fd_leaks):
    with UnixCanBus(CHANNEL, host=True) as host:
        with UnixCanBus(CHANNEL) as a, UnixCanBus(CHANNEL) as b:
            pump(host)  # accept both
            for k in range(20):
                a.send(can.Message(arbitration_id=0x200 + k, data=bytes([k]), is_extended_id=False))
            got_host = [m.arbitration_id for m in pump(host)]
            assert got_host == [0x200 + k for k in range(20)]
            assert [receive(b).arbitration_id for _ in range(20)] == got_host, "relayed to the other client"
            assert a.recv(0.05) is None, "a sender does not hear itself"
            host.send(FRAMES[0])
            assert receive(a).arbitration_id == receive(b).arbitration_id == 0x080


def test_canopen_sdo_over_the_channel():
    """canopen's own SDO client and server, each on its python-can bus of the channel."""
    server_net, client_net = canopen.Network(), canopen.Network()
    with UnixCanBus(CHANNEL, host=True) as host_bus:
        server_net.bus = host_bus
        server_net.connect()
        try:
            client_net.connect(interface="dreamer_unix", channel=CHANNEL)
            local = canopen.LocalNode(5, str(DRIVE_EDS))
            server_net.add_node(local)
            remote = canopen.RemoteNode(5, str(DRIVE_EDS))
            client_net.add_node(remote)
            remote.sdo[0x6076].raw = 4321
            assert local.sdo[0x6076].raw == 4321
            assert remote.sdo[0x6076].raw == 4321
        finally:
            client_net.disconnect()
            server_net.disconnect()


def test_a_participant_that_does_not_read_loses_frames_and_never_stalls_the_host(no_fd_leaks):
    with UnixCanBus(CHANNEL, host=True) as host, UnixCanBus(CHANNEL) as idle, UnixCanBus(CHANNEL) as reader:
        pump(host)
        start = time.monotonic()
        for k in range(5000):
            host.send(can.Message(arbitration_id=0x181, data=k.to_bytes(4, "little"), is_extended_id=False))
            if k % 100 == 0:
                while reader.recv(0.0) is not None:
                    pass
        assert time.monotonic() - start < 5.0
        assert host.dropped > 0, "the idle client's socket filled up"
        assert idle.recv(0.0) is not None, "it keeps what fitted"


def test_when_the_host_goes_the_client_hears_nothing_and_cannot_send(no_fd_leaks):
    host = UnixCanBus(CHANNEL, host=True)
    with UnixCanBus(CHANNEL) as client:
        pump(host)
        host.shutdown()
        start = time.monotonic()
        assert client.recv(0.1) is None
        assert 0.09 < time.monotonic() - start < 1.0, "waits its timeout, does not spin"
        with pytest.raises(can.CanOperationError, match="host is gone"):
            client.send(FRAMES[0])
    assert not channel_path(CHANNEL).exists(), "the host removes its socket"


def test_a_client_whose_process_is_gone_is_dropped_by_the_host(no_fd_leaks):
    with UnixCanBus(CHANNEL, host=True) as host:
        client = UnixCanBus(CHANNEL)
        pump(host)
        client.shutdown()
        pump(host)
        assert not host._clients
        host.send(FRAMES[0])  # nobody there: nothing to do


def test_a_send_the_host_cannot_take_raises_instead_of_blocking_the_caller(no_fd_leaks):
    with UnixCanBus(CHANNEL, host=True) as host, UnixCanBus(CHANNEL) as client:
        pump(host)
        with pytest.raises(can.CanOperationError, match="full"):
            for _ in range(100_000):  # the host does not read
                client.send(FRAMES[1], timeout=0.0)
        start = time.monotonic()
        with pytest.raises(can.CanOperationError, match="full"):
            client.send(FRAMES[1], timeout=0.05)
        assert time.monotonic() - start < 1.0
        reading = threading.Thread(target=pump, args=(host, 0.3))
        reading.start()
        client.send(FRAMES[1], timeout=1.0)  # room again once the host reads
        reading.join()


def test_one_host_per_channel_and_a_dead_hosts_socket_is_replaced(no_fd_leaks):
    with UnixCanBus(CHANNEL, host=True):
        with pytest.raises(can.CanInitializationError, match="another process hosts it"):
            UnixCanBus(CHANNEL, host=True)
    stale = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)  # a host that died without removing its file
    stale.bind(str(channel_path(CHANNEL)))
    stale.close()
    with UnixCanBus(CHANNEL, host=True) as host, UnixCanBus(CHANNEL) as client:
        client.send(FRAMES[1])
        assert same_frame(receive(host), FRAMES[1])


def test_bad_channels_and_a_missing_host_are_named():
    with pytest.raises(can.CanInitializationError, match=r"channel '\.\./x'"):
        UnixCanBus("../x")
    with pytest.raises(can.CanInitializationError, match=r"channel nobody: no process hosts it"):
        UnixCanBus("nobody")


def test_hosted_channels_are_detected():
    with UnixCanBus(CHANNEL, host=True):
        assert {"interface": "dreamer_unix", "channel": CHANNEL} in can.detect_available_configs("dreamer_unix")


def test_the_hosts_descriptor_is_readable_while_any_frame_waits(no_fd_leaks):
    """A select loop (or python-can's asyncio Notifier) on fileno() gets every frame, one recv per wake-up."""
    with UnixCanBus(CHANNEL, host=True) as host, UnixCanBus(CHANNEL) as client:
        pump(host)
        for k in range(3):
            client.send(can.Message(arbitration_id=0x100 + k, data=b"", is_extended_id=False))
        got = []
        while select.select((host.fileno(),), (), (), 0.2)[0]:
            msg = host.recv(0.0)
            if msg is not None:
                got.append(msg.arbitration_id)
        assert got == [0x100, 0x101, 0x102]


def test_a_client_waiting_forever_on_a_gone_host_returns_when_shut_down(no_fd_leaks):
    host = UnixCanBus(CHANNEL, host=True)
    client = UnixCanBus(CHANNEL)
    pump(host)
    host.shutdown()
    assert client.recv(0.0) is None  # sees the host gone
    result = []
    waiting = threading.Thread(target=lambda: result.append(client.recv(None)))
    waiting.start()
    time.sleep(0.2)
    assert waiting.is_alive(), "None: it waits (does not spin out at once)"
    client.shutdown()
    waiting.join(2.0)
    assert result == [None]
