"""One side's connection to one CAN bus of a topology: a canopen Network on a python-can Bus.

Both the master and the stand-in open one `BusLink` per topology bus (python-can's
virtual interface deep-copies every frame once per other Bus on a channel, so one
Bus per channel per side). canopen's Network handles NMT, SDO, EMCY and the
heartbeats; the cyclic PDOs and SYNC skip it: `send_pdo` builds the frame
directly (an FD frame with bit-rate switch on an FD bus), and cyclic handlers are
plain Network subscriptions, called on the Network's notifier thread.

A side that wants the cycle's frames on its own thread (the master: no thread
hand-offs in the 1 kHz path) calls `take_over()` once its notifier is no longer
needed, then `receive()`: every frame still goes to the Network's subscribers, so
EMCY, SDO and heartbeat handling go on, now on the caller's thread.

`TrafficCounter` watches everything the link receives: frames whose COB-ID no
handler expects are counted as unknown (and otherwise ignored), and handlers count
malformed frames (wrong length) themselves.
"""

from __future__ import annotations

import logging
import queue
import socket
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass

import can
import canopen
from can.interfaces.virtual import VirtualBus, channels_lock

from hw_bridge.errors import BridgeError
from hw_bridge.pdo import SYNC_COB_ID
from hw_bridge.topology import BusSpec
from hw_bridge.unix_can import INTERFACE as UNIX_INTERFACE

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrafficStats:
    """Counts of frames received on one side's buses: total, with no expected COB-ID, and rejected as malformed."""

    received: int
    unknown: int
    malformed: int

    @classmethod
    def total(cls, stats: Iterable[TrafficStats]) -> TrafficStats:
        """The sum over several buses."""
        stats = list(stats)
        return cls(sum(s.received for s in stats), sum(s.unknown for s in stats), sum(s.malformed for s in stats))


class TrafficCounter(can.Listener):
    """Counts received frames; `expected` is the set of COB-IDs some handler of this side consumes."""

    def __init__(self) -> None:
        self.expected: set[int] = set()
        self.received = 0
        self.unknown = 0
        self.malformed = 0
        self._lock = threading.Lock()

    def on_message_received(self, msg: can.Message) -> None:
        """Count a received frame; unknown if no handler expects its COB-ID, or it is a remote or extended frame."""
        self.received += 1  # one notifier thread per bus writes its own link's counter
        if msg.arbitration_id not in self.expected or msg.is_remote_frame or msg.is_extended_id:
            self.unknown += 1

    def count_malformed(self) -> None:
        """Count a frame a handler rejected as malformed (from any handler's thread: locked)."""
        with self._lock:
            self.malformed += 1

    def stats(self) -> TrafficStats:
        """The counts so far."""
        return TrafficStats(self.received, self.unknown, self.malformed)


class CopyingVirtualBus(VirtualBus):
    """python-can's virtual bus, with a field-wise copy of each frame in place of its deep copy,
    and a C queue in place of its Python one.

    VirtualBus.send deep-copies a frame once per other bus on the channel (copy.deepcopy through
    Message.__deepcopy__: ~15 us here, the largest single cost of a simulated cycle's ~40 frames).
    A frame's fields are immutable values except its data, which each copy gets afresh: all the
    deep copy protects. The receive queue is a queue.SimpleQueue (unbounded, like VirtualBus's
    default queue.Queue(0), with the same put/get signatures): a Queue's put and get take a
    Condition and a lock in Python each time, a third of a frame's cost. With no filters set,
    recv takes the queue's next frame as it is (BusABC.recv's loop only matches filters and
    logs each frame at level 9). Everything else (the channel registry, timestamps, is_rx) is
    VirtualBus's, so these buses share channels with plain `virtual` ones, such as an independent
    master's. Built directly, not through can.Bus: python-can's config files do not apply (the
    topology says everything a virtual bus takes).
    """

    def __init__(self, channel: str, **kwargs) -> None:
        if kwargs.get("rx_queue_size", 0):
            raise BridgeError(f"rx_queue_size {kwargs['rx_queue_size']}: a copying virtual bus's queue is unbounded")
        super().__init__(channel=channel, **kwargs)
        with channels_lock:
            index = next(i for i, q in enumerate(self.channel) if q is self.queue)
            self.queue = self.channel[index] = queue.SimpleQueue()

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame, waiting up to timeout s (None: forever); None if none came. With filters set, VirtualBus's
        own recv."""
        if self._filters is not None:
            return super().recv(timeout)
        self._check_if_open()
        try:
            return self.queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Put a field-wise copy of msg on every other bus's queue of the channel (and on this bus's own with
        receive_own_messages); can.CanOperationError if a queue refuses it."""
        self._check_if_open()
        timestamp = msg.timestamp if self.preserve_timestamps else time.time()
        data = bytes(msg.data)  # each Message below makes its own bytearray of it
        all_sent = True
        for bus_queue in self.channel:
            if bus_queue is self.queue and not self.receive_own_messages:
                continue
            copy = can.Message(
                timestamp=timestamp,
                arbitration_id=msg.arbitration_id,
                is_extended_id=msg.is_extended_id,
                is_remote_frame=msg.is_remote_frame,
                is_error_frame=msg.is_error_frame,
                channel=self.channel_id,
                dlc=msg.dlc,
                data=data,
                is_fd=msg.is_fd,
                is_rx=bus_queue is not self.queue,
                bitrate_switch=msg.bitrate_switch,
                error_state_indicator=msg.error_state_indicator,
            )
            try:
                bus_queue.put(copy, block=True, timeout=timeout)
            except queue.Full:
                all_sent = False
        if not all_sent:
            raise can.CanOperationError("Could not send message to one or more recipients")


class BusLink:
    """A canopen Network connected to the bus `spec` describes, with a traffic counter."""

    def __init__(self, spec: BusSpec) -> None:
        self.spec = spec
        self.network = canopen.Network()
        # The notifier thread polls with this timeout; stopping waits for it (canopen's default is 1 s).
        self.network.NOTIFIER_CYCLE = 0.05
        self.counter = TrafficCounter()
        self.counter.expected.add(SYNC_COB_ID)
        self.network.listeners.append(self.counter)
        self._messages: dict[int, can.Message] = {}
        self._sync = can.Message(arbitration_id=SYNC_COB_ID, data=b"", is_extended_id=False)
        self.unsent = 0  # cycle frames the interface could not take
        self.bus: can.BusABC | None = None

    def connect(self, host: bool = False) -> None:
        """Open the bus (a CopyingVirtualBus for the virtual interface, can.Bus otherwise) and connect the Network to
        it, notifier started; BridgeError if it cannot be opened (for SocketCAN, with the reason socketcan_unavailable
        finds). host: this side hosts the channel where the interface has hosts (dreamer_unix: the stand-in)."""
        kwargs: dict = {"interface": self.spec.interface, "channel": self.spec.channel}
        if host and self.spec.interface == UNIX_INTERFACE:
            kwargs["host"] = True
        if self.spec.interface not in ("virtual", UNIX_INTERFACE):  # buses in software have no bit timing
            kwargs["bitrate"] = self.spec.bitrate
            if self.spec.fd:
                kwargs["data_bitrate"] = self.spec.data_bitrate
        if self.spec.fd:
            kwargs["fd"] = True
        try:
            if self.spec.interface == "virtual":
                kwargs.pop("interface")
                self.bus = CopyingVirtualBus(**kwargs)
            else:
                self.bus = can.Bus(**kwargs)
        except (OSError, can.CanError, ValueError) as exc:  # python-can: ValueError for a channel it cannot use
            reason = socketcan_unavailable(self.spec.channel) if self.spec.interface == "socketcan" else None
            raise BridgeError(
                f"bus {self.spec.name}: cannot open {self.spec.interface}:{self.spec.channel}: {reason or exc}"
            ) from exc
        self.network.bus = self.bus
        self.network.connect()

    def disconnect(self) -> None:
        """Disconnect the Network, which shuts the bus down; nothing if not connected."""
        if self.bus is not None:
            self.network.disconnect()
            self.bus = None

    def take_over(self) -> None:
        """Stop the notifier thread: from now on frames are received only by `receive`."""
        self.network.notifier.stop()

    def receive(self, timeout_s: float) -> bool:
        """Receive and dispatch one frame (waiting up to timeout_s); False if none came.

        The frame goes to the two listeners the notifier fed: the traffic counter, and the Network's
        subscribers as canopen's MessageListener would send it (data frames only; a callback's
        exception is logged, not raised), without its node scanner, which nothing here reads: that
        dispatch was a sixth of a simulated cycle.
        """
        msg = self.bus.recv(timeout_s)
        if msg is None:
            return False
        self.dispatch(msg)
        return True

    def dispatch(self, msg: can.Message) -> None:
        """A received frame to the traffic counter and the Network's subscribers (see `receive`)."""
        self.counter.on_message_received(msg)
        if not (msg.is_error_frame or msg.is_remote_frame):
            callbacks = self.network.subscribers.get(msg.arbitration_id)
            if callbacks:
                try:
                    for callback in callbacks:
                        callback(msg.arbitration_id, msg.data, msg.timestamp)
                except Exception as exc:  # as canopen's MessageListener: a handler's error stops no cycle
                    log.error("bus %s: handler of COB-ID 0x%X failed: %s", self.spec.name, msg.arbitration_id, exc)

    def subscribe(self, cob_id: int, callback) -> None:
        """Call callback(cob_id, data, timestamp) on the receiving thread for every frame with this COB-ID."""
        self.counter.expected.add(cob_id)
        self.network.subscribe(cob_id, callback)

    def expect(self, *cob_ids: int) -> None:
        """COB-IDs that canopen's own services consume (SDO, NMT, EMCY, heartbeat): not unknown."""
        self.counter.expected.update(cob_ids)

    def send_pdo(self, cob_id: int, data: bytes) -> None:
        """A PDO frame: CAN FD with bit-rate switch on an FD bus, classical otherwise (see `_send`).

        One Message per COB-ID, reused: every interface copies or serialises a frame in send().
        """
        msg = self._messages.get(cob_id)
        if msg is None:
            msg = self._messages[cob_id] = can.Message(
                arbitration_id=cob_id, is_extended_id=False, is_fd=self.spec.fd, bitrate_switch=self.spec.fd
            )
        msg.data, msg.dlc = data, len(data)
        self._send(msg)

    def send_sync(self) -> None:
        """SYNC without a counter: a classical frame with no data (see `_send`)."""
        self._send(self._sync)

    def _send(self, msg: can.Message) -> None:
        """A cycle frame, never waiting for room: a frame the interface cannot take at once (its queue full, the
        other side gone) is counted as unsent and dropped, so the cycle goes on and its missing answer shows as
        lost feedback."""
        try:
            with self.network.send_lock:
                self.bus.send(msg, timeout=0.0)
        except can.CanError as exc:
            if not self.unsent:
                log.warning("bus %s: a frame could not be sent (%s); counting the others", self.spec.name, exc)
            self.unsent += 1


def socketcan_unavailable(channel: str) -> str | None:
    """Why the SocketCAN interface `channel` cannot be opened on this machine, or None if it can."""
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no AF_CAN"
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return f"the kernel has no CAN sockets (AF_CAN: {exc.strerror})"
    try:
        sock.bind((channel,))
    except OSError as exc:
        return f"no SocketCAN interface {channel!r} ({exc.strerror}); e.g. `ip link add dev {channel} type vcan`"
    finally:
        sock.close()
    return None
