"""How the workstation reaches the robot: through the CAN bridge (the product path) or directly.

Bridge: the CiA 402 master in this process, on the topology's buses, and the
MuJoCo stand-in drives on the other side of them. On the `sim` topology's
dreamer_unix channels the stand-in runs in its own process (workstation.sim_process,
started here unless a `workstation simulate` already hosts the channels); served in
this process instead (`in_one_process`: the scenarios, the tests) the same channels
are python-can virtual buses and the master serves the stand-in while it waits for
feedback, deterministically. The operator's "arm the drives" is the master's enable
of every group; what then runs is up to the controller's enable flags. Direct: the
bridge-less backend, kept for comparison.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

from control_core.backend import Backend
from hw_bridge.direct import DirectBackend
from hw_bridge.master import CanMaster, Group
from hw_bridge.recording import BusRecorder
from hw_bridge.sim_world import SimWorld, WorldTruth, WorldView
from hw_bridge.standin import StandIn, world_for
from hw_bridge.topology import Topology, load_topology
from hw_bridge.unix_can import INTERFACE as UNIX_INTERFACE
from hw_bridge.unix_can import is_hosted
from workstation.errors import WorkstationError
from workstation.sim_process import SimProcess


@dataclass(frozen=True)
class RobotLink:
    """The backend and a label of the path it takes, e.g. "bridge (sim topology)"; master None when direct;
    world: the simulated world (in this process or the stand-in's), None on real buses or a stand-in someone
    else started."""

    backend: Backend
    path: str
    master: CanMaster | None = None
    world: WorldView | None = None


@dataclass(frozen=True)
class LinkOptions:
    """direct: skip the bridge; topology: a preset or a TOML file; record: a log file for the bus
    traffic, bring-up included (candump format for `.log`); in_one_process: serve the stand-in of a
    topology on dreamer_unix channels in this process, on virtual buses (deterministic, for scenarios)."""

    direct: bool = False
    topology: str = "sim"
    record: Path | None = None
    in_one_process: bool = False

    def __post_init__(self) -> None:
        if self.direct and self.record is not None:
            raise WorkstationError(f"--record {self.record}: the direct path has no bus to record (leave out --direct)")

    @cached_property
    def bus_topology(self) -> Topology:
        """The topology, loaded and checked once (on virtual buses if in_one_process)."""
        topology = load_topology(self.topology)
        return topology.in_one_process() if self.in_one_process else topology

    @property
    def standin_process(self) -> bool:
        """Whether the stand-in runs in a process of its own (the topology's buses cross processes)."""
        return not self.direct and self.bus_topology.across_processes


HEADLESS_FEEDBACK_WAIT_S = 0.5
BRIDGE = LinkOptions(in_one_process=True)  # the scenarios' path: the sim topology served here, no recording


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
        yield RobotLink(DirectBackend(world), "direct", world=world)
        return
    topo = options.bus_topology
    with standin_on(topo, world, options.record) as standin:
        # Headless runs are not real time: a cycle starved by the machine must not read as a lost drive.
        with CanMaster(topo, feedback_wait_s=HEADLESS_FEEDBACK_WAIT_S) as master:
            master.enable(Group.ALL)
            # After bring-up (whose SDO needs the stand-in's own thread), the master serves the stand-in
            # while it waits for feedback: a simulated cycle then has no thread hand-off.
            master.idle = standin.lockstep()
            yield RobotLink(master, f"bridge ({topo.name} topology)", master, world)


@contextmanager
def open_process_link(
    options: LinkOptions, scene: str, start: WorldTruth | None = None, start_x: float = 0.0, paced: bool = True
) -> Iterator[RobotLink]:
    """Reach the stand-in of its own process over the topology's dreamer_unix channels: the one a `workstation
    simulate` already hosts them for (its world unseen here), else one started here for `scene`, from `start` (or
    with the base at world x = start_x). Paced, a cycle's feedback is waited for 50 ms at most; unpaced, as long as a
    headless run in one process."""
    topo = options.bus_topology
    with ExitStack() as stack:
        hosted = [b.channel for b in topo.buses if b.interface == UNIX_INTERFACE and is_hosted(b.channel)]
        if hosted and len(hosted) < len(topo.buses):
            raise WorkstationError(
                f"channels {', '.join(hosted)} are hosted, the others not: stop the process hosting them"
            )
        if hosted:
            world, who = None, "a stand-in another process runs"
        else:
            sim = stack.enter_context(SimProcess(options.topology, scene, start, start_x))
            world, who = sim.world, f"stand-in process {sim.process.pid}"
        if options.record is not None:
            stack.enter_context(BusRecorder(topo, options.record))
        wait_s = CanMaster.DEFAULT_FEEDBACK_WAIT_S if paced else HEADLESS_FEEDBACK_WAIT_S
        master = stack.enter_context(CanMaster(topo, feedback_wait_s=wait_s))
        master.enable(Group.ALL)
        yield RobotLink(master, f"bridge ({topo.name} topology, {who})", master, world)


@contextmanager
def standin_on(
    topology: Topology,
    world: SimWorld,
    record: Path | None = None,
    *,
    after_cycle: Callable[[], None] | None = None,
    priority: int | None = None,
) -> Iterator[StandIn]:
    """The stand-in drives of `world` on the topology's buses, their traffic recorded to `record` if given (see
    StandIn for after_cycle and priority)."""
    with ExitStack() as stack:
        standin = StandIn(topology, world, after_cycle=after_cycle, priority=priority)
        hosts = topology.across_processes  # the stand-in hosts the channels: the recorder joins them after it
        if hosts:
            stack.enter_context(standin)
        if record is not None:
            stack.enter_context(BusRecorder(topology, record))
        if not hosts:
            stack.enter_context(standin)  # recorded from its boot-up messages on
        yield standin
