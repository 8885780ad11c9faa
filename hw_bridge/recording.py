"""Recording the bus traffic as a candump-compatible log, with python-can's Logger.

A tap opens one more Bus on each of the topology's channels and logs every frame
it sees, both directions (on a virtual channel every other Bus receives a frame;
on SocketCAN every socket does, the local ones included). A `.log` file is
written in candump's `-l` format, so `candump`/`canplayer` and python-can's
player (`python -m can.player FILE`) replay it; other suffixes pick python-can's
other formats (`.asc`, `.blf`, `.csv`, ...).
"""

from __future__ import annotations

from pathlib import Path

import can

from hw_bridge.errors import BridgeError, RecordingError
from hw_bridge.topology import Topology


class BusRecorder:
    """Records all traffic on `topology`'s buses into `path` while started (a context manager)."""

    def __init__(self, topology: Topology, path: Path) -> None:
        self.topology = topology
        self.path = Path(path)
        self._buses: list[can.BusABC] = []
        self._notifier: can.Notifier | None = None
        self._logger: can.Listener | None = None

    def start(self) -> BusRecorder:
        """Open the log file, then a Bus on each of the topology's channels, and log every frame from here on; returns
        self. RecordingError if the file cannot be written, BridgeError if a bus cannot be opened (nothing is left
        open)."""
        # The file first: a path that cannot be written (or a suffix python-can has no writer for) is
        # refused before any bus is opened.
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._logger = can.Logger(self.path)
        except (OSError, ValueError) as exc:
            raise RecordingError(self.path, str(exc)) from exc
        for spec in self.topology.buses:
            kwargs = {"fd": True} if spec.fd else {}
            try:
                self._buses.append(can.Bus(interface=spec.interface, channel=spec.channel, **kwargs))
            except (OSError, can.CanError, ValueError) as exc:  # python-can: ValueError for a channel it cannot use
                self.stop()
                raise BridgeError(
                    f"bus {spec.name}: cannot open {spec.interface}:{spec.channel} to record it: {exc}"
                ) from exc
        # One file fed by a thread per bus: the Notifier serialises its listeners' calls. It gets a
        # forwarder, whose stop() is Listener's no-op, so that the Logger outlives the readers (stop).
        self._notifier = can.Notifier(self._buses, [_Forward(self._logger)], timeout=0.1)
        return self

    def stop(self) -> None:
        """Log what the buses still hold, close the log file and the buses; nothing if not started."""
        if self._notifier is not None:
            # The Notifier's readers stop where they are; what they had not taken yet is the traffic's
            # tail (hundreds of frames of a fast burst), logged here after them, in each bus's order.
            self._notifier.stop()
            self._notifier = None
            for bus in self._buses:
                while (msg := bus.recv(0.0)) is not None:
                    self._logger.on_message_received(msg)
        if self._logger is not None:
            self._logger.stop()
            self._logger = None
        for bus in self._buses:
            bus.shutdown()
        self._buses.clear()

    def __enter__(self) -> BusRecorder:
        return self.start()

    def __exit__(self, *_exc) -> None:
        self.stop()


class _Forward(can.Listener):
    """Passes frames on to `target` and leaves stopping it to the owner."""

    def __init__(self, target: can.Listener) -> None:
        self.target = target

    def on_message_received(self, msg: can.Message) -> None:
        self.target.on_message_received(msg)
