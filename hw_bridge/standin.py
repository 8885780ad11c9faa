"""The stand-in: Dreamer's 12 drives and its IMU as CANopen nodes on the topology's buses, played by MuJoCo.

It answers on the bus exactly as the real amplifiers would (hw_bridge/PROTOCOL.md),
so any CANopen master can be tested against it. The SYNC is the clock: once the
SYNC of a cycle has arrived on every bus (each bus delivers its frames in order,
so every RPDO of the cycle is in), the drives latch their RPDOs, every node
samples and sends its TPDOs, and the physics advances one control period under
the latched torques (cyclic synchronous timing: `_cycle`).

Every bus is served on its own terms, as if its drives were alone on it: SDO,
NMT, heartbeat and EMCY frames are served as they arrive, on every bus, whether
or not any master clocks; a cycle frame (a SYNC, a drive's RPDO) that arrives
after its bus's SYNC waits for the next cycle. The cycle steps once every
clocked bus has its SYNC. A bus whose SYNC is still awaited when another bus
carries its next one (the master has gone on to the next cycle without it), or
SYNC_LOST_S after another bus's, is unclocked, and the cycles go on without it
until it carries a SYNC again (hw_bridge/PROTOCOL.md says what its drives do
meanwhile). The lap decides in a running master's own pace; the time only for
a master that sends one SYNC and waits, and it is long enough that a master
preempted between its buses is still waited for.

One thread serves every bus (canopen's notifier threads are stopped), polling
each. A master in the same process may
instead serve the stand-in itself while it waits for feedback (`lockstep()`, as the
scenarios do): the same dispatch and cycle, on the master's thread.

In-process: `with StandIn(topology, world): ...` opens its own python-can buses.
As its own process: `workstation simulate --topology sim` (it hosts the dreamer_unix
channels, hw_bridge/unix_can.py), which `workstation serve` starts for the sim link.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import can
import numpy as np

from control_core.loop import request_fifo
from hw_bridge.can_bus import BusLink, TrafficStats
from hw_bridge.drive_node import SimulatedDrive
from hw_bridge.errors import BridgeError
from hw_bridge.imu_node import SimulatedImu
from hw_bridge.pdo import MASTER_NODE_ID, SYNC_COB_ID, JointScaling, heartbeat_cob_id
from hw_bridge.recent import RecentValues
from hw_bridge.sim_world import ImuNoise, SimWorld
from hw_bridge.topology import BusSpec, Topology
from hw_bridge.unix_can import INTERFACE as UNIX_INTERFACE

log = logging.getLogger(__name__)
STOPPED_SPEED = 0.05  # rad/s: a quick-stopping joint slower than this has stopped
SIMULATED_INTERFACES = ("virtual", UNIX_INTERFACE)  # besides SocketCAN's vcan* channels
CYCLE_HISTORY = 10_000  # cycles whose duration StandInStats keeps
POLL_S = 0.002  # s: how long the server waits on one bus for its SYNC before looking at the others (each
# wake-up takes the GIL from the controller; SDO on another bus waits at most this long)
SYNC_LOST_S = 1.0  # s: a bus still without its SYNC this long after another bus's is unclocked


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

    def __init__(
        self,
        topology: Topology,
        world: SimWorld,
        *,
        after_cycle: Callable[[], None] | None = None,
        priority: int | None = None,
    ) -> None:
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
        self.scaling = JointScaling.from_joints(topology.joints)  # the drives' torque: see _drive_scaling
        self.drives: tuple[SimulatedDrive, ...] = ()
        self.imu: SimulatedImu | None = None
        self._synced: set[str] = set()  # buses whose SYNC of the coming cycle is in
        self._unclocked: set[str] = set()  # buses the cycles go on without, until their next SYNC
        self._first_sync_s: float | None = None  # when the coming cycle's first SYNC came in
        self._lapped = False  # a synced bus has carried the SYNC of the cycle after
        self._held: dict[str, deque[can.Message]] = {name: deque() for name in self.links}
        self._bus_drives: dict[str, tuple[SimulatedDrive, ...]] = {}
        self.cycles = 0
        self._cycle_s = RecentValues(CYCLE_HISTORY)
        self._rated: tuple[int, ...] = ()
        self._scaling = self.scaling
        self.after_cycle = after_cycle  # called after each period's physics (a side channel's update)
        self.priority = priority  # SCHED_FIFO priority asked for the serving thread (None: normal)
        self.scheduling = "normal"  # what the serving thread got, in words
        self._stop = threading.Event()
        self._server: threading.Thread | None = None

    # -- life cycle -------------------------------------------------------------------------------
    def start(self) -> StandIn:
        """Open the buses, power the nodes on (boot-up messages), start serving."""
        for link in self.links.values():
            link.connect(host=True)
            link.take_over()
        self.drives = tuple(SimulatedDrive(j, self.links[j.bus]) for j in self.topology.joints)
        self.imu = SimulatedImu(self.topology.imu.node_id, self.links[self.topology.imu.bus])
        self._bus_drives = {name: tuple(d for d in self.drives if d.spec.bus == name) for name in self.links}
        for name, link in self.links.items():
            link.subscribe(SYNC_COB_ID, lambda _c, _d, _t, bus=name: self._on_sync(bus))
            link.subscribe(heartbeat_cob_id(MASTER_NODE_ID), lambda _c, _d, _t, bus=name: self._on_heartbeat(bus))
        for node in (*self.drives, self.imu):
            node.power_on()
        self._stop.clear()
        self._server = threading.Thread(target=self._serve, name="standin", daemon=True)
        self._server.start()
        return self

    def stop(self) -> None:
        """Stop serving, wait for the serving thread and disconnect the buses."""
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
        """The simulated drive of a joint (TopologyError for a name not in ACTUATED_JOINTS)."""
        return self.drives[self.topology.joint_index(joint)]

    def stats(self) -> StandInStats:
        """The counters so far: cycles stepped, traffic over all buses, and recent cycle durations."""
        traffic = TrafficStats.total(link.counter.stats() for link in self.links.values())
        return StandInStats(self.cycles, traffic.received, traffic.unknown, traffic.malformed, self._cycle_s.values())

    # -- the cycle --------------------------------------------------------------------------------
    def _serve(self) -> None:
        if self.priority is not None:
            self.scheduling = request_fifo(self.priority)
            log.info("stand-in: serving thread %s", self.scheduling)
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
                self._take(waiting, POLL_S)

    def _serve_pending(self) -> str | None:
        """Serve what has come in on every bus and step the cycle once every clocked bus has its SYNC.

        Returns None if the cycle was stepped, else the bus to wait on (one whose SYNC is awaited).
        """
        for name in self.links:
            while self._take(name, 0.0):
                pass
        awaited = [name for name in self.links if name not in self._synced and name not in self._unclocked]
        if self._synced and awaited and (self._lapped or time.monotonic() - self._first_sync_s > SYNC_LOST_S):
            self._unclocked.update(awaited)
            awaited = []
        if self._synced and not awaited:
            synced, self._synced, self._first_sync_s, self._lapped = self._synced, set(), None, False
            self._cycle(synced)
            for name in synced:
                self._release(name)
            return None
        self._check_heartbeats()
        return awaited[0] if awaited else next(iter(self.links))

    def _take(self, bus: str, timeout_s: float) -> bool:
        """Receive one frame of `bus` (waiting up to timeout_s): a cycle frame after the bus's SYNC is held
        for the next cycle, anything else served at once. False if none came."""
        link = self.links[bus]
        msg = link.bus.recv(timeout_s)
        if msg is None:
            return False
        if bus in self._synced and self._is_cycle_frame(bus, msg.arbitration_id):
            self._held[bus].append(msg)
            self._lapped |= msg.arbitration_id == SYNC_COB_ID
        else:
            link.dispatch(msg)
        return True

    def _is_cycle_frame(self, bus: str, cob_id: int) -> bool:
        return cob_id == SYNC_COB_ID or any(d.rpdo.cob_id == cob_id for d in self._bus_drives[bus])

    def _release(self, bus: str) -> None:
        """After a cycle: the frames `bus` held for it, in order, up to its next SYNC."""
        held, link = self._held[bus], self.links[bus]
        while held and bus not in self._synced:
            link.dispatch(held.popleft())

    def _on_sync(self, bus: str) -> None:
        if not self._synced:
            self._first_sync_s = time.monotonic()
        self._synced.add(bus)
        self._unclocked.discard(bus)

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

    def _cycle(self, synced: set[str]) -> None:
        """One control period, as drives in cyclic synchronous mode run it: the drives of the buses in
        `synced` latch the RPDOs received before the SYNC, the drives and the IMU sample the joints and
        send their TPDOs, then the physics advances one period under the latched torques. A torque
        therefore acts one period after the sample it was computed from, as on the real robot, and the
        master's control of the next period overlaps this period's physics."""
        start = time.perf_counter()
        self._check_heartbeats()
        clocked = [d.spec.bus in synced for d in self.drives]
        for d, on in zip(self.drives, clocked, strict=True):
            if on:
                d.on_sync()
        enabled = [d.torque_enabled for d in self.drives]
        targets = [d.target_per_mille() if on else 0 for d, on in zip(self.drives, enabled, strict=True)]
        s = self._drive_scaling()
        fb = self.world.feedback()
        rows = zip(
            s.counts(fb.position).tolist(),
            s.counts_per_s(fb.velocity).tolist(),
            s.per_mille(fb.torque).tolist(),
            (np.abs(fb.velocity) < STOPPED_SPEED).tolist(),
            strict=True,
        )
        for d, on, (position, velocity, torque_pm, stopped) in zip(self.drives, clocked, rows, strict=True):
            d.publish(position, velocity, torque_pm, stopped, send=on)
        if self.imu.link.spec.name in synced:
            self.imu.publish(fb.imu_quat, fb.imu_gyro, fb.imu_accel)
        self.world.set_enabled(np.array(enabled))
        self.world.step(s.torque_si(targets))
        if self.after_cycle is not None:
            self.after_cycle()
        self._cycle_s.record(time.perf_counter() - start)
        self.cycles += 1

    def _drive_scaling(self) -> JointScaling:
        """The topology's scaling with each drive's own rated torque (0x6076, as its master last wrote it):
        a drive's torque is per mille of what it was told its motor is."""
        rated = tuple(d.rated_torque_mnm for d in self.drives)
        if rated != self._rated:
            s = self.scaling
            self._rated = rated
            self._scaling = JointScaling(s.counts_per_rad, np.array(rated) / 1000.0, s.direction)
        return self._scaling

    def _on_heartbeat(self, bus: str) -> None:
        now = time.monotonic()
        for d in self.drives:
            if d.spec.bus == bus:
                d.heard_master(now)
