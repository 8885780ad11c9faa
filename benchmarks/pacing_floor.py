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


def measure(work_s: float, seconds: float, priority: int | None = None) -> dict:
    """The paced loop around a spin of work_s per tick for `seconds` (in a thread asking for SCHED_FIFO
    at priority, as the product's loop does, or in this thread at normal priority): ticks, missed
    deadlines and their percentage, ticks started late (over 1.5 ms after the one before), the
    longest gap between ticks (ms) and the scheduling the loop got."""
    ticks = round(seconds / PERIOD_S)
    work = SpinWork(work_s)
    loop = ControlLoop(work, work, PERIOD_S, paced=True, history=ticks)
    if priority is None:
        stats = loop.run(ticks)
    else:
        loop.start(priority)
        time.sleep(seconds)
        loop.stop()
        stats = loop.stats()
    gaps = np.diff(work.starts) * 1e3
    return {
        "ticks": stats.ticks,
        "missed": stats.missed,
        "missed_pct": 100 * stats.miss_ratio,
        "late": int(np.count_nonzero(gaps > 1.5)),
        "longest_gap_ms": float(gaps.max()),
        "scheduling": loop.scheduling,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0, help="wall seconds per workload")
    parser.add_argument("--work-us", type=float, nargs="+", default=[50.0, 300.0, 700.0])
    parser.add_argument("--priority", type=int, default=None, help="run the loop at SCHED_FIFO this priority")
    args = parser.parse_args()
    for work_us in args.work_us:
        r = measure(work_us * 1e-6, args.seconds, args.priority)
        print(
            f"spin {work_us:5.0f} us per tick, {r['ticks']} ticks ({r['scheduling']}): missed {r['missed']} "
            f"deadlines ({r['missed_pct']:.3f} %), ticks late {r['late']}, "
            f"longest gap between ticks {r['longest_gap_ms']:.1f} ms"
        )


if __name__ == "__main__":
    main()
