"""How the workstation reaches the robot: through the CAN bridge (the product path) or directly.

Bridge: the MuJoCo stand-in drives on the topology's buses and the CiA 402
master in this process (the `sim` topology: python-can virtual buses). The
operator's "arm the drives" is the master's enable of every group; what then
runs is up to the controller's enable flags. Direct: the bridge-less backend,
kept for comparison.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

from control_core.backend import Backend
from hw_bridge.direct import DirectBackend
from hw_bridge.master import CanMaster, Group
from hw_bridge.recording import BusRecorder
from hw_bridge.sim_world import SimWorld
from hw_bridge.standin import StandIn, world_for
from hw_bridge.topology import Topology, load_topology
from workstation.errors import WorkstationError


@dataclass(frozen=True)
class RobotLink:
    """The backend and a label of the path it takes, e.g. "bridge (sim topology)"; master None when direct."""

    backend: Backend
    path: str
    master: CanMaster | None = None


@dataclass(frozen=True)
class LinkOptions:
    """direct: skip the bridge; topology: a preset or a TOML file; record: a log file for the bus
    traffic, bring-up included (candump format for `.log`)."""

    direct: bool = False
    topology: str = "sim"
    record: Path | None = None

    def __post_init__(self) -> None:
        if self.direct and self.record is not None:
            raise WorkstationError(f"--record {self.record}: the direct path has no bus to record (leave out --direct)")

    @cached_property
    def bus_topology(self) -> Topology:
        """The topology, loaded and checked once."""
        return load_topology(self.topology)


HEADLESS_FEEDBACK_WAIT_S = 0.5
BRIDGE = LinkOptions()  # the product path: the sim topology, no recording


def world_for_link(scene: str, period_s: float, options: LinkOptions = BRIDGE) -> SimWorld:
    """The simulated world for `scene`; on the bridge, at the topology's rate (which must be period_s)
    and with the IMU noise it configures."""
    if options.direct:
        return SimWorld(scene, period_s)
    topo = options.bus_topology
    if abs(topo.period_s - period_s) > 1e-12:
        raise WorkstationError(
            f"topology {topo.name}: control rate {topo.control_rate_hz} Hz, expected {1 / period_s:g} Hz"
        )
    return world_for(topo, scene)


@contextmanager
def open_link(world: SimWorld, options: LinkOptions = BRIDGE) -> Iterator[RobotLink]:
    """Reach `world` through the bridge (the stand-in and the master, in this process), or directly."""
    if options.direct:
        yield RobotLink(DirectBackend(world), "direct")
        return
    topo = options.bus_topology
    with standin_on(topo, world, options.record) as standin:
        # Headless runs are not real time: a cycle starved by the machine must not read as a lost drive.
        with CanMaster(topo, feedback_wait_s=HEADLESS_FEEDBACK_WAIT_S) as master:
            master.enable(Group.ALL)
            # After bring-up (whose SDO needs the stand-in's own thread), the master serves the stand-in
            # while it waits for feedback: a simulated cycle then has no thread hand-off.
            master.idle = standin.lockstep()
            yield RobotLink(master, f"bridge ({topo.name} topology)", master)


@contextmanager
def standin_on(topology: Topology, world: SimWorld, record: Path | None = None) -> Iterator[StandIn]:
    """The stand-in drives of `world` on the topology's buses, their traffic recorded to `record` if given."""
    with ExitStack() as stack:
        if record is not None:
            stack.enter_context(BusRecorder(topology, record))
        yield stack.enter_context(StandIn(topology, world))
