"""Helpers for the CAN bridge tests: a topology on private virtual channels, and bus-level pokes."""

from __future__ import annotations

import dataclasses
import itertools
import time

import can

from hw_bridge.topology import Topology, load_topology

_run = itertools.count()


def private_topology(source: str = "sim") -> Topology:
    """The preset served in this process (virtual buses), with channels no other test uses (python-can's virtual
    channels are process-wide)."""
    topo = load_topology(source).in_one_process()
    n = next(_run)
    buses = tuple(dataclasses.replace(b, channel=f"{b.channel}_t{n}") for b in topo.buses)
    return dataclasses.replace(topo, buses=buses)


def tap(topology: Topology, bus: str) -> can.BusABC:
    """One more Bus on a topology's channel: sees both sides' frames and can inject its own."""
    spec = topology.bus(bus)
    return can.Bus(interface=spec.interface, channel=spec.channel, fd=spec.fd)


def wait_until(condition, timeout_s: float = 2.0, step_s: float = 0.002) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(step_s)
    return condition()
