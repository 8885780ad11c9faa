"""The stand-in: Dreamer's 12 drives and its IMU as CANopen nodes on the topology's buses, played by MuJoCo.

It answers on the bus exactly as the real amplifiers would (hw_bridge/PROTOCOL.md),
so any CANopen master can be tested against it. The SYNC is the clock: once the
SYNC of a cycle has arrived on every bus (each bus delivers its frames in order,
so every RPDO of the cycle is in), the drives apply their latched RPDOs, the
physics advances one control period, and every node sends its TPDOs.

One thread serves every bus (canopen's notifier threads are stopped): it reads
each bus up to that bus's SYNC and then leaves it alone until the cycle is
stepped, so frames of the next cycle wait in the bus's queue; while a SYNC is
outstanding it polls, so SDO and NMT keep being served and the drives' heartbeat
consumers keep running even when no master clocks. A master in the same process may
instead serve the stand-in itself while it waits for feedback (`lockstep()`, as the
scenarios do): the same dispatch and cycle, on the master's thread.

In-process: `with StandIn(topology, world): ...` opens its own python-can buses.
As its own process: `workstation simulate --topology vcan`.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from hw_bridge.can_bus import BusLink, TrafficStats
from hw_bridge.drive_node import SimulatedDrive
from hw_bridge.errors import BridgeError
from hw_bridge.imu_node import SimulatedImu
from hw_bridge.pdo import MASTER_NODE_ID, SYNC_COB_ID, JointScaling, heartbeat_cob_id
from hw_bridge.recent import RecentValues
from hw_bridge.sim_world import ImuNoise, SimWorld
from hw_bridge.topology import BusSpec, Topology

log = logging.getLogger(__name__)
STOPPED_SPEED = 0.05  # rad/s: a quick-stopping joint slower than this has stopped
SIMULATED_INTERFACES = ("virtual",)  # besides SocketCAN's vcan* channels
CYCLE_HISTORY = 10_000  # cycles whose duration StandInStats keeps
POLL_S = 0.002  # s: how long the server waits on one bus for its SYNC before looking at the others (each
# wake-up takes the GIL from the controller; SDO on another bus waits at most this long)


@dataclass(frozen=True)
class StandInStats:
    """cycles: physics periods stepped; frames received, unknown (no node expects the COB-ID) and
    malformed (wrong length) over all buses; cycle_s: s, how long each of the last CYCLE_HISTORY
    cycles took from its last SYNC in to its last TPDO out (the drives, the physics and the IMU)."""

    cycles: int
    received: int
    unknown: int
    malformed: int
    cycle_s: np.ndarray = field(repr=False)


def world_for(topology: Topology, scene: str, seed: int = 0) -> SimWorld:
    """A simulated world for `scene` at the topology's rate, with its IMU noise."""
    imu = topology.imu
    return SimWorld(scene, topology.period_s, ImuNoise(imu.noise_quat, imu.noise_gyro, imu.noise_accel), seed)


def _simulated_bus(bus: BusSpec) -> bool:
    return bus.interface in SIMULATED_INTERFACES or bus.channel.startswith("vcan")


def is_simulated(topology: Topology) -> bool:
    """Whether every bus of the topology is one the stand-in may serve (virtual or vcan, never real drives)."""
    return all(_simulated_bus(b) for b in topology.buses)


class StandIn:
    """The drives and the IMU of `topology`, on their buses, moving the joints of `world`."""

    def __init__(self, topology: Topology, world: SimWorld) -> None:
        if not is_simulated(topology):
            # On a real bus the stand-in would answer in place of the amplifiers.
            bus = next(b for b in topology.buses if not _simulated_bus(b))
            raise BridgeError(
                f"bus {bus.name} is {bus.interface}:{bus.channel}: the stand-in runs only on virtual "
                "or vcan buses, never beside real drives"
            )
        if abs(world.period_s - topology.period_s) > 1e-12:
            raise BridgeError(f"world period {world.period_s} s: expected the topology's {topology.period_s} s")
        self.topology = topology
        self.world = world
        self.links = {b.name: BusLink(b) for b in topology.buses}
        self.scaling = JointScaling.from_joints(topology.joints)
        self.drives: tuple[SimulatedDrive, ...] = ()
        self.imu: SimulatedImu | None = None
        self._synced: set[str] = set()
        self.cycles = 0
        self._cycle_s = RecentValues(CYCLE_HISTORY)
        self._stop = threading.Event()
        self._server: threading.Thread | None = None

    # -- life cycle -------------------------------------------------------------------------------
    def start(self) -> StandIn:
        """Open the buses, power the nodes on (boot-up messages), start serving."""
        for link in self.links.values():
            link.connect()
            link.take_over()
        self.drives = tuple(SimulatedDrive(j, self.links[j.bus]) for j in self.topology.joints)
        self.imu = SimulatedImu(self.topology.imu.node_id, self.links[self.topology.imu.bus])
        for name, link in self.links.items():
            link.subscribe(SYNC_COB_ID, lambda _c, _d, _t, bus=name: self._synced.add(bus))
            link.subscribe(heartbeat_cob_id(MASTER_NODE_ID), lambda _c, _d, _t, bus=name: self._on_heartbeat(bus))
        for node in (*self.drives, self.imu):
            node.power_on()
        self._stop.clear()
        self._server = threading.Thread(target=self._serve, name="standin", daemon=True)
        self._server.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._server is not None:
            self._server.join()
            self._server = None
        for link in self.links.values():
            link.disconnect()

    def __enter__(self) -> StandIn:
        return self.start()

    def __exit__(self, *_exc) -> None:
        self.stop()

    def drive(self, joint: str) -> SimulatedDrive:
        return self.drives[self.topology.joint_index(joint)]

    def stats(self) -> StandInStats:
        traffic = TrafficStats.total(link.counter.stats() for link in self.links.values())
        return StandInStats(self.cycles, traffic.received, traffic.unknown, traffic.malformed, self._cycle_s.values())

    # -- the cycle --------------------------------------------------------------------------------
    def _serve(self) -> None:
        try:
            self._serve_buses()
        except Exception:
            # A robot whose simulation broke falls silent on the bus (the master then declares
            # its drives lost); say why here, where it happened.
            log.exception("stand-in: the simulation stopped")
            raise

    def _serve_buses(self) -> None:
        while not self._stop.is_set():
            waiting = self._serve_pending()
            if waiting is not None:
                waiting.receive(POLL_S)

    def _serve_pending(self) -> BusLink | None:
        """Dispatch what has come in, up to each bus's SYNC, and step the cycle once every SYNC is in.

        Returns None if the cycle was stepped, else a bus whose SYNC is still outstanding.
        """
        waiting = None
        for name, link in self.links.items():
            while name not in self._synced and link.receive(0.0):
                pass
            if waiting is None and name not in self._synced:
                waiting = link
        if waiting is None:  # the cycle's SYNC is in on every bus
            self._synced.clear()
            self._cycle()
        else:
            self._check_heartbeats()
        return waiting

    def lockstep(self) -> Callable[[], bool]:
        """Stop the server thread; return the function that serves the stand-in from now on.

        For a master in the same process: it calls the returned function while it waits for a
        cycle's feedback (CanMaster.idle), so that a simulated cycle costs no thread hand-offs
        (the server thread's wake-ups and the GIL's passes between it and the master were about
        a third of a cycle: 532 against 770 Hz unpaced in benchmarks/bridge_cycle.py). The
        function dispatches what came in and steps the cycle if its SYNC is in on every bus; it
        returns whether it stepped. Frames still cross the buses: the stand-in sees only what a
        drive on the bus would. Served so, the stand-in's time moves only while its master runs
        cycles: a master that stops also stops the physics (its heartbeat consumers are checked
        only when served). A simulation that breaks falls silent on the bus, as it does on its
        own thread: the exception is logged here, not raised into the master, which then
        declares the drives lost.
        """
        if self._server is None:
            raise BridgeError("lockstep(): the stand-in is not started")
        self._stop.set()
        self._server.join()
        self._server = None
        broken = False

        def serve() -> bool:
            nonlocal broken
            if broken:
                return False
            try:
                return self._serve_pending() is None
            except Exception:
                log.exception("stand-in: the simulation stopped")
                broken = True
                return False

        return serve

    def _check_heartbeats(self) -> None:
        now = time.monotonic()
        for d in self.drives:
            d.check_master(now)

    def _cycle(self) -> None:
        start = time.perf_counter()
        self._check_heartbeats()
        for d in self.drives:
            d.on_sync()
        enabled = [d.torque_enabled for d in self.drives]
        targets = [d.target_per_mille() if on else 0 for d, on in zip(self.drives, enabled, strict=True)]
        torque = self.scaling.torque_si(targets)
        self.world.set_enabled(np.array(enabled))
        self.world.step(torque)
        fb = self.world.feedback()
        s = self.scaling
        rows = zip(
            s.counts(fb.position).tolist(),
            s.counts_per_s(fb.velocity).tolist(),
            s.per_mille(fb.torque).tolist(),
            (np.abs(fb.velocity) < STOPPED_SPEED).tolist(),
            strict=True,
        )
        for d, (position, velocity, torque_pm, stopped) in zip(self.drives, rows, strict=True):
            d.publish(position, velocity, torque_pm, stopped)
        self.imu.publish(fb.imu_quat, fb.imu_gyro, fb.imu_accel)
        self._cycle_s.record(time.perf_counter() - start)
        self.cycles += 1

    def _on_heartbeat(self, bus: str) -> None:
        now = time.monotonic()
        for d in self.drives:
            if d.spec.bus == bus:
                d.heard_master(now)
