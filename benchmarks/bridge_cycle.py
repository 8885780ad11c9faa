"""The CAN bridge in the closed loop: `python benchmarks/bridge_cycle.py [--seconds S] [--process-seconds S]`.

The robot standing enabled on the flat with the control step in the loop, first
with the stand-in in its own process (`workstation simulate`, as `workstation
serve` runs the sim link: the dreamer_unix channels between the two processes),
then in this process on the same channels as python-can virtual buses, served by
its own thread and then by the master while it waits for feedback
(StandIn.lockstep, as the scenarios run it).

Its own process, paced at 1 kHz for --process-seconds (the loop's thread asking
for SCHED_FIFO 50, the stand-in's for 49, as serve runs them), then unpaced:
deadlines met, complete cycles, the realtime factor, and the workstation's side of
a cycle alone, the CPU time of the loop's thread per tick (the master's sends,
receives and codecs plus the control step; the stand-in's process not counted),
beside the machine's phase: Pinocchio's computeAllTerms and bare 1 kHz pacing
(pacing_floor.py) measured just before.

In this process, paced and unpaced: CPU use, SYNC-to-last-feedback latency (p50,
p99), incomplete cycles, missed deadlines or the highest closed-loop rate, where a
cycle's time goes (the stand-in's cycle included). Then the bridge alone: the same
cycle with a fixed command and no control step, its rate the ceiling of any
controller's through this bridge. With --scenario, the unpaced realtime factor of
slope-guide through the bridge (in one process, as `workstation scenario` runs it).
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pinocchio as pin
from pacing_floor import measure as pacing_floor  # benchmarks/ is on sys.path when this runs as a script

from control_core.backend import DriveCommand
from control_core.core import ControlCore
from control_core.intent import IntentBox
from control_core.loop import REALTIME_PRIORITY, ControlLoop, request_fifo
from hw_bridge.master import CanMaster, Group
from hw_bridge.sim_world import SimWorld
from hw_bridge.standin import StandIn, world_for
from hw_bridge.topology import Topology, load_topology
from models.controller_model import build_controller_model
from models.joints import N_ACTUATED
from workstation.sim_process import SimProcess


@contextmanager
def bridge(lockstep: bool) -> Iterator[tuple[Topology, SimWorld, StandIn, CanMaster]]:
    """Master and stand-in on the sim topology in this process, the robot on the flat, every drive enabled."""
    topo = load_topology("sim").in_one_process()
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


def enabled_core(cm, master: CanMaster, period_s: float, start: np.ndarray) -> ControlCore:
    """The core with both groups enabled, its enable sequence run (not measured): then the whole law runs."""
    box = IntentBox()
    box.update(upper_body_enabled=True, base_enabled=True)
    core = ControlCore(cm, period_s, box, start)
    loop = ControlLoop(master, core, period_s, paced=False)
    while not core.arm_shaped:
        loop.tick()
    loop.run(300)
    return core


def cpu_timed(loop: ControlLoop) -> list[float]:
    """Record each tick's CPU time of the calling thread (s) into the returned list."""
    samples: list[float] = []
    tick = loop.tick

    def timed_tick():
        t0 = time.thread_time()
        report = tick()
        samples.append(time.thread_time() - t0)
        return report

    loop.tick = timed_tick
    return samples


def machine_phase(cm) -> str:
    """Pinocchio's computeAllTerms median and bare 1 kHz pacing's missed deadlines (SCHED_FIFO 50, 5 s): the
    machine's phase, as it stands just before a measurement."""
    model, data = cm.model, cm.model.createData()
    q, v = cm.neutral(), np.zeros(model.nv)
    floor = []
    for _ in range(2000):
        t0 = time.perf_counter()
        pin.computeAllTerms(model, data, q, v)
        floor.append(time.perf_counter() - t0)
    pacing = pacing_floor(300e-6, 5.0, REALTIME_PRIORITY)
    return (
        f"computeAllTerms median {1e6 * np.median(floor):.0f} us; bare pacing (300 us of work a tick): "
        f"{pacing['missed_pct']:.3f} % missed, {pacing['scheduling']}"
    )


def own_process(seconds: float, paced: bool, cm) -> None:
    """The stand-in in its own process, as serve's sim link runs it; this thread the loop's."""
    topo = load_topology("sim")
    scheduling = request_fifo(REALTIME_PRIORITY) if paced else "normal"
    with SimProcess("sim", "flat") as sim, CanMaster(topo) as master:
        master.enable(Group.ALL)
        core = enabled_core(cm, master, topo.period_s, sim.world.truth().qpos[0:3].copy())
        before = master.stats()
        loop = ControlLoop(master, core, topo.period_s, paced=paced, history=round(seconds / topo.period_s))
        cpu = cpu_timed(loop)
        ticks = round(seconds / topo.period_s)
        stats = loop.run(ticks)
        after = master.stats()
    if paced:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    cycles, incomplete = after.cycles - before.cycles, after.incomplete - before.incomplete
    label = f"paced at 1 kHz, loop thread {scheduling}" if paced else "unpaced"
    print(f"stand-in in its own process, {label}: {ticks} ticks in {stats.wall_s:.2f} s")
    if paced:
        print(f"  deadlines met:                       {100 * (1 - stats.miss_ratio):.2f} % ({stats.missed} missed)")
    else:
        print(f"  realtime factor:                     {stats.realtime_factor:.2f}")
    print(f"  complete cycles:                     {100 * (1 - incomplete / cycles):.2f} % ({incomplete} incomplete)")
    c50, c99 = np.percentile(np.array(cpu) * 1e6, [50, 99])
    print(f"  workstation side, loop thread's CPU: median {c50:5.0f} us   p99 {c99:5.0f} us  (target 350 / 700)")
    for name, p in stats.phases.items():
        print(f"  {name:<8} median {1e6 * p.median_s:7.0f} us   p99 {1e6 * p.p99_s:7.0f} us")


def run(seconds: float, paced: bool, lockstep: bool, cm) -> None:
    with bridge(lockstep) as (topo, world, standin, master):
        core = enabled_core(cm, master, topo.period_s, world.data.qpos[0:3].copy())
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
    parser.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per measurement in one process")
    parser.add_argument(
        "--process-seconds", type=float, default=30.0, help="paced seconds with the stand-in in its own process"
    )
    parser.add_argument("--scenario", action="store_true", help="also run slope-guide unpaced through the bridge")
    args = parser.parse_args()
    cm = build_controller_model()
    print(f"machine: {machine_phase(cm)}")
    own_process(args.process_seconds, True, cm)
    own_process(args.seconds, False, cm)
    print(f"machine: {machine_phase(cm)}")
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
