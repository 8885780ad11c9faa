"""Recording the bus traffic as a candump-compatible log, with python-can's Logger.

A tap opens one more Bus on each of the topology's channels and logs every frame
it sees, both directions (on a virtual channel every other Bus receives a frame;
on SocketCAN every socket does, the local ones included). A `.log` file is
written in candump's `-l` format, so `candump`/`canplayer` and python-can's
player (`python -m can.player FILE`) replay it; other suffixes pick python-can's
other formats (`.asc`, `.blf`, `.csv`, ...).
"""

from __future__ import annotations

import threading
from pathlib import Path

import can

from hw_bridge.topology import Topology


class _Locked(can.Listener):
    """One log file fed by one notifier thread per bus: writes must not interleave."""

    def __init__(self, inner: can.Listener) -> None:
        self.inner = inner
        self._lock = threading.Lock()

    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            self.inner.on_message_received(msg)

    def stop(self) -> None:
        self.inner.stop()


class BusRecorder:
    """Records all traffic on `topology`'s buses into `path` while started (a context manager)."""

    def __init__(self, topology: Topology, path: Path) -> None:
        self.topology = topology
        self.path = Path(path)
        self._buses: list[can.BusABC] = []
        self._notifier: can.Notifier | None = None
        self._logger: _Locked | None = None

    def start(self) -> BusRecorder:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        for spec in self.topology.buses:
            kwargs = {"fd": True} if spec.fd else {}
            self._buses.append(can.Bus(interface=spec.interface, channel=spec.channel, **kwargs))
        self._logger = _Locked(can.Logger(self.path))
        self._notifier = can.Notifier(self._buses, [self._logger], timeout=0.1)
        return self

    def stop(self) -> None:
        if self._notifier is not None:
            self._notifier.stop()
            self._notifier = None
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
