"""What this machine lets a 1 kHz loop hold: `python benchmarks/pacing_floor.py [--seconds S]`.

Runs the product's ControlLoop, paced at 1 kHz, around a stand-in workload that
only spins for W us per tick (no bus, no physics, no controller), for several W,
and prints the deadlines it missed and the longest stall. Whatever this loses is
lost by the machine (the scheduler, other tenants), not by the code: it is the
floor under the missed deadlines of `bridge_cycle.py`. On a machine without a
real-time kernel and an isolated core, expect stalls of several milliseconds.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from control_core.loop import ControlLoop

PERIOD_S = 1e-3


class SpinWork:
    """Backend and core in one: the tick's whole work is a spin of `work_s` in the estimate phase."""

    def __init__(self, work_s: float) -> None:
        self.work_s = work_s
        self.starts: list[float] = []

    def read(self) -> None:
        self.starts.append(time.perf_counter())

    def estimate(self, _fb) -> None:
        end = time.perf_counter() + self.work_s
        while time.perf_counter() < end:
            pass

    def control(self, _fb, _est) -> tuple[None, None]:
        return None, None

    def write(self, _command) -> None:
        pass


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0, help="wall seconds per workload")
    parser.add_argument("--work-us", type=float, nargs="+", default=[50.0, 300.0, 700.0])
    args = parser.parse_args()
    ticks = round(args.seconds / PERIOD_S)
    for work_us in args.work_us:
        work = SpinWork(work_us * 1e-6)
        loop = ControlLoop(work, work, PERIOD_S, paced=True, history=ticks)
        stats = loop.run(ticks)
        gaps = np.diff(work.starts) * 1e3
        print(
            f"spin {work_us:5.0f} us per tick, {ticks} ticks: missed {stats.missed} deadlines "
            f"({100 * stats.miss_ratio:.3f} %), ticks late {np.count_nonzero(gaps > 1.5)}, "
            f"longest gap between ticks {gaps.max():.1f} ms"
        )


if __name__ == "__main__":
    main()
