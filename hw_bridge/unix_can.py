"""A CAN bus between the processes of one machine: the python-can interface `dreamer_unix`, over Unix sockets.

One process hosts a channel (`host=True`, the stand-in): it listens on a Unix
SOCK_SEQPACKET socket named after the channel in `socket_dir()`; every other bus on
the channel (a master, a recorder, any python-can program: `can.Bus(interface=
"dreamer_unix", channel="dreamer_base")`) connects to it. A frame one participant
sends reaches every other participant once, in the order the host saw it: the host
relays its clients' frames to one another as it receives them. Each datagram is one
frame in python-can's SocketCAN layout (`build_can_frame`'s bytes: 16 classical, 72
FD), so a frame keeps its FD and bit-rate-switch flags.

Nothing stays on the machine's network: the sockets are files in a directory only
this user may enter. The interface is registered through python-can's `can.interface`
entry point (pyproject.toml), so python-can finds it by name.

A client that stops reading loses frames and never stalls the others, as a CAN
controller whose receive FIFO overflows: the host drops a frame for a client whose
socket is full (counted in `dropped`). The host relays as it receives, so the host must
keep receiving (the stand-in serves its buses all the time): a host that stops reading
holds its clients' frames back, and their sends then fail. A send that cannot be queued
within its timeout (default: none, it waits) raises can.CanOperationError, as does any
send after the other side is gone; the host gone, a client's `recv` returns None once
its timeout has passed.

The channel name is a file name ([A-Za-z0-9_.-], at most 64 characters). Linux only
(SOCK_SEQPACKET on Unix sockets).
"""

from __future__ import annotations

import errno
import logging
import os
import re
import select
import socket
import struct
import tempfile
import threading
import time
from collections import deque
from pathlib import Path

import can
from can.broadcastmanager import ThreadBasedCyclicSendTask
from can.interfaces.socketcan.constants import (
    CAN_EFF_FLAG,
    CAN_ERR_FLAG,
    CAN_RTR_FLAG,
    CANFD_BRS,
    CANFD_ESI,
    CANFD_FDF,
    CANFD_MTU,
    MAX_29_BIT_ID,
)
from can.util import CAN_FD_DLC

log = logging.getLogger(__name__)

INTERFACE = "dreamer_unix"
SOCKET_DIR_ENV = "DREAMER_CAN_DIR"
_CHANNEL = re.compile(r"[A-Za-z0-9_.-]{1,64}")
_BACKLOG = 16


def socket_dir() -> Path:
    """Where the channels' sockets are: $DREAMER_CAN_DIR, else dreamer-can-<uid> in the temporary directory."""
    configured = os.environ.get(SOCKET_DIR_ENV)
    return Path(configured) if configured else Path(tempfile.gettempdir()) / f"dreamer-can-{os.getuid()}"


def channel_path(channel: str) -> Path:
    """The socket of `channel` (a can.CanInitializationError if the name is not a plain file name)."""
    if not isinstance(channel, str) or not _CHANNEL.fullmatch(channel) or channel in (".", ".."):
        raise can.CanInitializationError(f"channel {channel!r}: expected 1-64 characters of A-Z a-z 0-9 _ . -")
    return socket_dir() / channel


def is_hosted(channel: str) -> bool:
    """Whether a process hosts `channel` now (its socket accepts a connection)."""
    try:
        UnixCanBus._connect(channel_path(channel)).close()
    except can.CanInitializationError:
        return False
    return True


# python-can's SocketCAN header (can_id, len, flags, pad, len8_dlc) and, per payload size, the CAN FD length
# that holds it: encode/decode below make and read python-can's layout byte for byte (test_unix_can checks),
# without build_can_frame's search of the length table and logging calls on every frame (4 us of a 1 kHz
# cycle's 43 frames each).
_HEADER = struct.Struct("=IBB1xB")
_FD_LENGTH = tuple(min(n for n in CAN_FD_DLC if n >= size) for size in range(65))
_PAD = bytes(64)


def encode(msg: can.Message) -> bytes:
    """msg in SocketCAN's layout: 16 bytes classical, 72 FD (python-can's build_can_frame, the same bytes)."""
    can_id = msg.arbitration_id
    if msg.is_extended_id:
        can_id |= CAN_EFF_FLAG
    if msg.is_remote_frame:
        can_id |= CAN_RTR_FLAG
    if msg.is_error_frame:
        can_id |= CAN_ERR_FLAG
    data = bytes(msg.data)
    flags = CANFD_FDF if msg.is_fd else 0
    if msg.bitrate_switch:
        flags |= CANFD_BRS
    if msg.error_state_indicator:
        flags |= CANFD_ESI
    length = msg.dlc if msg.is_remote_frame else _FD_LENGTH[len(data)]
    room = 64 if msg.is_fd else 8
    return _HEADER.pack(can_id, length, flags, msg.dlc) + data + _PAD[: room - len(data)]


def decode(frame: bytes, channel: str) -> can.Message:
    """A received frame (SocketCAN layout) as a can.Message, stamped now (python-can's dissect_can_frame's reading)."""
    can_id, length, flags, len8_dlc = _HEADER.unpack_from(frame)
    fd = len(frame) == CANFD_MTU
    if length > 64 or _FD_LENGTH[length] != length:
        length = _FD_LENGTH[min(length, 64)]
    dlc = length
    if not fd:
        flags = 0
        if length == 8 and 8 < len8_dlc <= 15:
            dlc = len8_dlc
    extended = bool(can_id & CAN_EFF_FLAG)
    return can.Message(
        timestamp=time.time(),
        arbitration_id=can_id & MAX_29_BIT_ID,
        is_extended_id=extended,
        is_remote_frame=bool(can_id & CAN_RTR_FLAG),
        is_error_frame=bool(can_id & CAN_ERR_FLAG),
        is_fd=fd,
        bitrate_switch=bool(flags & CANFD_BRS),
        error_state_indicator=bool(flags & CANFD_ESI),
        dlc=dlc,
        data=frame[8 : 8 + length],
        channel=channel,
        is_rx=True,
    )


class UnixCanBus(can.BusABC):
    """One participant of a channel: its host (host=True), or a client of the process that hosts it."""

    def __init__(self, channel: str, host: bool = False, can_filters=None, **kwargs) -> None:
        path = channel_path(channel)
        self.channel = channel
        self.channel_info = f"{INTERFACE} {'hosting' if host else 'on'} {path}"
        self.host = host
        self.dropped = 0  # frames not delivered to a participant whose socket was full
        self._inbox: deque[can.Message] = deque()
        self._clients: dict[int, socket.socket] = {}
        self._open = True
        self._peer_gone = False
        self._path = path
        if host:
            self._listener = self._bind(path)
            self._epoll = select.epoll()
            self._epoll.register(self._listener.fileno(), select.EPOLLIN)
        else:
            self._socket = self._connect(path)
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)

    # -- opening ----------------------------------------------------------------------------------
    @staticmethod
    def _bind(path: Path) -> socket.socket:
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        if path.exists():
            try:
                UnixCanBus._connect(path).close()
            except can.CanInitializationError:
                path.unlink()  # left by a host that died: nobody listens on it
            else:
                raise can.CanInitializationError(f"channel {path.name}: another process hosts it ({path})")
        listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            listener.bind(str(path))
            listener.listen(_BACKLOG)
        except OSError as exc:
            listener.close()
            raise can.CanInitializationError(f"channel {path.name}: cannot host it at {path}: {exc}") from exc
        listener.setblocking(False)
        return listener

    @staticmethod
    def _connect(path: Path) -> socket.socket:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            sock.connect(str(path))
        except OSError as exc:
            sock.close()
            raise can.CanInitializationError(
                f"channel {path.name}: no process hosts it ({path}: {exc.strerror or exc})"
            ) from exc
        sock.setblocking(False)
        return sock

    # -- receiving --------------------------------------------------------------------------------
    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame, waiting up to timeout s (None: forever); None if none came. With filters set,
        BusABC's recv (which matches them)."""
        if self._filters is not None:
            return super().recv(timeout)
        return self._recv_internal(timeout)[0]

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self._check_if_open()
        if self.host:
            return self._host_receive(timeout), False
        return self._client_receive(timeout), False

    def _client_receive(self, timeout: float | None) -> can.Message | None:
        sock = self._socket
        while True:
            if self._peer_gone:  # nothing will come: wait the timeout out (None: until shut down)
                if timeout is None:
                    while self._open:
                        time.sleep(0.05)
                elif timeout:
                    time.sleep(timeout)
                return None
            try:
                frame = sock.recv(CANFD_MTU)
            except BlockingIOError:
                if timeout == 0.0 or not select.select((sock,), (), (), timeout)[0]:
                    return None
                timeout = 0.0  # readable now; read it at once
                continue
            except OSError as exc:
                frame = b""
                log.warning("%s: %s", self.channel_info, exc)
            if frame:
                return decode(frame, self.channel)
            self._peer_gone = True
            log.warning("%s: the host closed the channel", self.channel_info)

    def _host_receive(self, timeout: float | None) -> can.Message | None:
        inbox = self._inbox
        deadline = None if timeout is None else time.monotonic() + timeout
        while not inbox:
            # One event, one frame: what is still waiting stays in the sockets, so the epoll's descriptor
            # (fileno) stays readable while any frame is (a select loop or an asyncio Notifier sees them all).
            events = self._epoll.poll(-1.0 if deadline is None else max(0.0, deadline - time.monotonic()), 1)
            if not events:
                return None  # the timeout passed
            fd = events[0][0]
            if fd == self._listener.fileno():
                self._accept()
            else:
                self._read_client(fd)
        return inbox.popleft()

    def _accept(self) -> None:
        while True:
            try:
                sock, _ = self._listener.accept()
            except BlockingIOError:
                return
            sock.setblocking(False)
            self._clients[sock.fileno()] = sock
            self._epoll.register(sock.fileno(), select.EPOLLIN)

    def _read_client(self, fd: int) -> None:
        """One frame of a client's socket: relayed to the other clients, kept for this host."""
        try:
            frame = self._clients[fd].recv(CANFD_MTU)
        except BlockingIOError:
            return
        except OSError:
            frame = b""
        if not frame:
            self._drop_client(fd)
            return
        self._deliver(frame, skip=fd)
        self._inbox.append(decode(frame, self.channel))

    def _drop_client(self, fd: int) -> None:
        self._epoll.unregister(fd)
        self._clients.pop(fd).close()

    # -- sending ----------------------------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Put msg on the channel: from a client, to the host (waiting up to timeout s, None: as long as it takes,
        for room in its socket; can.CanOperationError if there is none, or the host is gone); from the host, to
        every client with room for it (others drop it)."""
        self._check_if_open()
        frame = encode(msg)
        if self.host:
            self._deliver(frame, skip=-1)
            return
        if self._peer_gone:
            raise can.CanOperationError(f"{self.channel_info}: the host is gone")
        sock = self._socket
        while True:
            try:
                sock.send(frame)
                return
            except BlockingIOError:
                if timeout == 0.0 or not select.select((), (sock,), (), timeout)[1]:
                    raise can.CanOperationError(
                        f"{self.channel_info}: the host's socket is full (not read for {timeout} s)"
                    ) from None
            except OSError as exc:
                self._peer_gone = exc.errno in (errno.EPIPE, errno.ECONNRESET, errno.ENOTCONN)
                raise can.CanOperationError(f"{self.channel_info}: {exc}") from exc

    def _deliver(self, frame: bytes, skip: int) -> None:
        """The host's sending: the frame to every client but `skip`, dropped for a client with a full socket."""
        gone = []
        for fd, sock in self._clients.items():
            if fd == skip:
                continue
            try:
                sock.send(frame)
            except BlockingIOError:
                self.dropped += 1
            except OSError:
                gone.append(fd)
        for fd in gone:
            self._drop_client(fd)

    def _send_periodic_internal(self, msgs, period, duration=None, autostart=True, modifier_callback=None):
        """python-can's thread-based periodic task (a heartbeat), which goes on after a full socket and stops once the
        host is gone (python-can logs the error; its thread does not raise)."""
        if not hasattr(self, "_lock_send_periodic"):
            self._lock_send_periodic = threading.Lock()
        return ThreadBasedCyclicSendTask(
            bus=self,
            lock=self._lock_send_periodic,
            messages=msgs,
            period=period,
            duration=duration,
            on_error=lambda _exc: not self._peer_gone,
            autostart=autostart,
            modifier_callback=modifier_callback,
        )

    # -- the rest of python-can's interface -----------------------------------------------------------
    def fileno(self) -> int:
        """A descriptor that is readable when a frame may be waiting (the client's socket; the host's epoll)."""
        return self._epoll.fileno() if self.host else self._socket.fileno()

    def shutdown(self) -> None:
        """Close the sockets; the host also removes its socket file (its clients then see the channel closed)."""
        if not self._open:
            return
        self._open = False
        super().shutdown()
        if self.host:
            for fd in list(self._clients):
                self._drop_client(fd)
            self._epoll.close()
            self._listener.close()
            try:
                self._path.unlink()
            except FileNotFoundError:
                pass
        else:
            self._socket.close()

    def _check_if_open(self) -> None:
        if not self._open:
            raise can.CanOperationError(f"{self.channel_info}: the bus is shut down")

    @staticmethod
    def _detect_available_configs() -> list[dict]:
        """The channels whose sockets exist in socket_dir() (some may be left by a host that died)."""
        folder = socket_dir()
        if not folder.is_dir():
            return []
        return [
            {"interface": INTERFACE, "channel": p.name}
            for p in sorted(folder.iterdir())
            if p.is_socket() and _CHANNEL.fullmatch(p.name)
        ]
