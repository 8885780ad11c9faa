"""The CAN bridge in the closed loop: `python benchmarks/bridge_cycle.py [--seconds S] [--scenario]`.

Master and stand-in on the `sim` topology (python-can virtual buses, in this
process) with the control step in the loop, the robot standing enabled on the
flat; the stand-in served by its own thread, then by the master while it waits
for feedback (StandIn.lockstep, as the scenarios run it). Prints, paced at the
topology's 1 kHz: CPU use, SYNC-to-last-feedback latency (p50, p99), incomplete
cycles and missed deadlines; unpaced: the highest closed-loop rate reached; both:
where a cycle's time goes, the stand-in's cycle included. Then the bridge alone:
the same cycle with a fixed command and no control step, its rate the ceiling of
any controller's through this bridge. With --scenario, the unpaced realtime factor
of slope-guide through the bridge. (`pacing_floor.py` gives the deadlines the
machine itself loses at 1 kHz.)
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

from control_core.backend import DriveCommand
from control_core.core import ControlCore
from control_core.intent import IntentBox
from control_core.loop import ControlLoop
from hw_bridge.master import CanMaster, Group
from hw_bridge.sim_world import SimWorld
from hw_bridge.standin import StandIn, world_for
from hw_bridge.topology import Topology, load_topology
from models.controller_model import build_controller_model
from models.joints import N_ACTUATED


@contextmanager
def bridge(lockstep: bool) -> Iterator[tuple[Topology, SimWorld, StandIn, CanMaster]]:
    """Master and stand-in on the sim topology, the robot on the flat, every drive enabled."""
    topo = load_topology("sim")
    world = world_for(topo, "flat")
    with StandIn(topo, world) as standin, CanMaster(topo) as master:
        master.enable(Group.ALL)
        if lockstep:
            master.idle = standin.lockstep()
        yield topo, world, standin, master


class FixedCommand:
    """A core for ControlLoop that commands the same torques every tick: the loop times the bridge alone."""

    def __init__(self, command: DriveCommand) -> None:
        self.command = command

    def estimate(self, _fb) -> None:
        return None

    def control(self, _fb, _est) -> tuple[DriveCommand, None]:
        return self.command, None


def run(seconds: float, paced: bool, lockstep: bool, cm) -> None:
    with bridge(lockstep) as (topo, world, standin, master):
        box = IntentBox()
        box.update(upper_body_enabled=True, base_enabled=True)
        core = ControlCore(cm, topo.period_s, box, world.data.qpos[0:3].copy())
        loop = ControlLoop(master, core, topo.period_s, paced=False)
        while not core.arm_shaped:  # the enable sequence, not measured: then the whole law runs
            loop.tick()
        loop.run(300)
        before = master.stats()
        loop = ControlLoop(master, core, topo.period_s, paced=paced)
        cpu0, wall0 = time.process_time(), time.perf_counter()
        ticks = round(seconds / topo.period_s)
        stats = loop.run(ticks)
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
        after = master.stats()
        latency = after.latency_s[-ticks:] * 1e6
        cycles = after.cycles - before.cycles
        incomplete = after.incomplete - before.incomplete
        label = ("paced at 1 kHz" if paced else "unpaced") + (
            ", stand-in served by the master" if lockstep else ", stand-in on its thread"
        )
        print(f"{label}: {ticks} ticks in {wall:.2f} s")
        print(f"  CPU use (all threads):               {100 * cpu / wall:.0f} % of one core")
        p50, p99 = np.percentile(latency, [50, 99])
        print(f"  SYNC to last feedback:               p50 {p50:.0f} us   p99 {p99:.0f} us")
        print(
            f"  complete cycles:                     {100 * (1 - incomplete / cycles):.2f} % ({incomplete} incomplete)"
        )
        if paced:
            print(f"  missed deadlines:                    {stats.missed} ({100 * stats.miss_ratio:.1f} %)")
        else:
            print(f"  highest closed-loop rate:            {ticks / wall:.0f} Hz")
        for name, p in stats.phases.items():
            print(f"  {name:<8} median {1e6 * p.median_s:7.0f} us   p99 {1e6 * p.p99_s:7.0f} us")
        own = standin.stats()
        c50, c99 = np.percentile(own.cycle_s[-ticks:] * 1e6, [50, 99])
        print(f"  stand-in's cycle (in the write phase): median {c50:5.0f} us   p99 {c99:5.0f} us")
        print(f"  stand-in: {own}")


def bridge_alone(seconds: float) -> None:
    """Master and stand-in in lockstep, unpaced, a fixed command (zero torque, every drive enabled)."""
    with bridge(lockstep=True) as (topo, _world, standin, master):
        core = FixedCommand(DriveCommand(torque=np.zeros(N_ACTUATED), enable=np.ones(N_ACTUATED, bool)))
        ControlLoop(master, core, topo.period_s, paced=False).run(300)
        ticks = round(seconds / topo.period_s)
        stats = ControlLoop(master, core, topo.period_s, paced=False).run(ticks)
        s50, s99 = np.percentile(standin.stats().cycle_s[-ticks:] * 1e6, [50, 99])
    cycle = stats.phases["write"]  # the whole cycle: RPDOs, SYNCs, the stand-in's step, the feedback
    c50, c99 = 1e6 * cycle.median_s, 1e6 * cycle.p99_s
    print(f"bridge alone (no control step), unpaced, stand-in served by the master: {ticks} ticks")
    print(f"  cycle:                               median {c50:5.0f} us   p99 {c99:5.0f} us")
    print(f"  stand-in's cycle (physics included): median {s50:5.0f} us   p99 {s99:5.0f} us")
    print(f"  rate:                                {ticks / stats.wall_s:.0f} Hz")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per measurement")
    parser.add_argument("--scenario", action="store_true", help="also run slope-guide unpaced through the bridge")
    args = parser.parse_args()
    cm = build_controller_model()
    for lockstep in (False, True):
        run(args.seconds, True, lockstep, cm)
        run(args.seconds, False, lockstep, cm)
    bridge_alone(args.seconds)
    if args.scenario:
        from workstation.scenarios import run_scenario

        m = run_scenario("slope-guide")[0]
        print(f"slope-guide through the bridge, unpaced realtime factor: {m['realtime_factor']:.2f} ({m['path']})")


if __name__ == "__main__":
    main()
