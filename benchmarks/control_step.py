"""Speed of one control step: `python benchmarks/control_step.py [--ticks N] [--passes P] [--scenario]`.

Prints median and p99 of estimate + whole-body control on recorded bus
feedback (the robot standing and then led by the hand on the flat), of
Pinocchio's computeAllTerms on the same model (the floor any step pays), the
fastest of --passes passes over the last 200 ticks (the least noisy figure on a
shared machine; caches warm, so below the closed loop's cost), and, with
--scenario, the realtime factor of an unpaced slope-guide run without the CAN
bridge (benchmarks/bridge_cycle.py measures the bridge).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pinocchio as pin

from control_core.core import ControlCore
from control_core.intent import IntentBox
from hw_bridge.direct import DirectBackend
from hw_bridge.sim_world import SimWorld
from models.controller_model import build_controller_model


def record_feedback(cm, ticks: int):
    """Bus feedback of `ticks` ticks with the whole law on (after the arm is shaped), pushed by the hand halfway."""
    world = SimWorld("flat")
    backend = DirectBackend(world)
    box = IntentBox()
    box.update(upper_body_enabled=True, base_enabled=True)
    core = ControlCore(cm, 1e-3, box, world.data.qpos[0:3].copy())
    while not core.arm_shaped:
        command, _ = core.tick(backend.read())
        backend.write(command)
    frames = []
    for k in range(ticks):
        if k == ticks // 2:
            world.apply_hand_force(np.array([20.0, 0.0, 0.0]))
        fb = backend.read()
        frames.append(fb)
        command, _ = core.tick(fb)
        backend.write(command)
    return frames, core


def percentiles(samples: list[float]) -> str:
    a = np.array(samples) * 1e6
    return f"median {np.median(a):7.1f} us   p99 {np.percentile(a, 99):7.1f} us   (n={len(a)})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=2000)
    parser.add_argument("--scenario", action="store_true", help="also run slope-guide unpaced")
    parser.add_argument("--passes", type=int, default=15, help="passes over the last 200 ticks for the hot figure")
    args = parser.parse_args()
    cm = build_controller_model()
    frames, core = record_feedback(cm, args.ticks)

    estimate, control, step = [], [], []
    for fb in frames:
        t0 = time.perf_counter()
        est = core.estimate(fb)
        t1 = time.perf_counter()
        core.control(fb, est)
        t2 = time.perf_counter()
        estimate.append(t1 - t0)
        control.append(t2 - t1)
        step.append(t2 - t0)

    model, data = cm.model, cm.model.createData()
    q, v = cm.neutral(), np.zeros(cm.model.nv)
    floor = []
    for _ in range(args.ticks):
        t0 = time.perf_counter()
        pin.computeAllTerms(model, data, q, v)
        floor.append(time.perf_counter() - t0)

    print(f"control step (estimate + controller): {percentiles(step)}")
    print(f"  estimate:                           {percentiles(estimate)}")
    print(f"  control:                            {percentiles(control)}")
    print(f"pinocchio computeAllTerms (floor):    {percentiles(floor)}")
    # The least noisy figure on a shared machine: the fastest of several passes over the same
    # ticks (steal time and a neighbour's cache traffic only ever add), per tick.
    passes = []
    for _ in range(args.passes):
        t0 = time.perf_counter()
        for fb in frames[-200:]:
            core.control(fb, core.estimate(fb))
        passes.append((time.perf_counter() - t0) / len(frames[-200:]))
    print(f"hot step, fastest of {args.passes} passes:     {min(passes) * 1e6:7.1f} us per tick (200 ticks a pass)")
    print(f"ratio step / floor (medians):         {np.median(step) / np.median(floor):.1f}")
    if args.scenario:
        from workstation.robot_link import LinkOptions
        from workstation.scenarios import run_scenario

        m = run_scenario("slope-guide", link=LinkOptions(direct=True))[0]
        print(f"slope-guide unpaced realtime factor:  {m['realtime_factor']:.2f}")


if __name__ == "__main__":
    main()
