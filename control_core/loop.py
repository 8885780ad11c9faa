"""The fixed-rate control loop: read, estimate + control, write, at absolute deadlines.

Deadlines are t0 + k T. A tick that overruns skips the deadlines it missed
(counted) instead of bursting to catch up, so the robot never sees a flurry of
late commands. Unpaced, the loop runs back to back (headless runs, tests): the
simulated backend's SYNC is then the only clock, and runs are deterministic.
Per-phase durations are kept in a ring buffer for LoopStats.

A tick that raises ends the loop, and the loop's last act is a command that disables every
drive (zero torque, the brakes and dynamic braking hold the robot): in a thread the exception
would otherwise end the ticks while the bus master's heartbeat, sent from its own thread, keeps
the drives on their last torque. The exception is kept in `failure` and raised again.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from control_core.backend import Backend, DriveCommand
from control_core.core import ControlCore, TickReport
from control_core.errors import ConfigError

PHASES = ("read", "estimate", "control", "write")
REALTIME_PRIORITY = 50  # SCHED_FIFO priority of a control loop that wants real time (the robot's others: below)


def request_fifo(priority: int) -> str:
    """Ask for SCHED_FIFO for the calling thread; what it got, in words."""
    if not hasattr(os, "sched_setscheduler"):
        return "normal (this platform has no SCHED_FIFO)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        return f"normal (SCHED_FIFO {priority} refused: {exc.strerror})"
    return f"real-time (SCHED_FIFO {priority})"


@dataclass(frozen=True)
class PhaseTiming:
    """Durations of one phase over the recorded ticks, s."""

    median_s: float
    p99_s: float
    max_s: float


@dataclass(frozen=True)
class LoopStats:
    """ticks: run; missed: deadlines skipped after overruns; wall_s: elapsed; phases by name."""

    ticks: int
    missed: int
    period_s: float
    wall_s: float
    phases: dict[str, PhaseTiming]

    @property
    def miss_ratio(self) -> float:
        """The fraction of deadlines missed: skipped over run plus skipped."""
        return self.missed / max(self.ticks + self.missed, 1)

    @property
    def realtime_factor(self) -> float:
        """Control time run (ticks times the period) over wall time; inf before any wall time."""
        return self.ticks * self.period_s / self.wall_s if self.wall_s > 0 else float("inf")


class ControlLoop:
    """Runs a ControlCore on a Backend at fixed deadlines: read, estimate, control, write, each phase timed.

    period_s: the deadline spacing, s, in (0, 0.1]; paced: False runs the ticks back to back; on_tick: called with each
    tick's report, on the loop's thread; history: how many ticks' phase durations the ring keeps.
    """

    def __init__(
        self,
        backend: Backend,
        core: ControlCore,
        period_s: float,
        paced: bool = True,
        on_tick: Callable[[TickReport], None] | None = None,
        history: int = 100_000,
    ) -> None:
        if not (0 < period_s <= 0.1):
            raise ConfigError("period_s", period_s, "a period in (0, 0.1] s")
        self.backend, self.core = backend, core
        self.period_s, self.paced = period_s, paced
        self.on_tick = on_tick
        self._durations = np.zeros((history, len(PHASES)))
        self.ticks = 0
        self.missed = 0
        self._wall = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.failure: BaseException | None = None  # what ended the last run, if a tick raised
        self.scheduling = "normal (SCHED_OTHER)"  # the loop thread's scheduling, as start() got it

    def tick(self) -> TickReport:
        """One tick, unpaced: feedback read, estimated and controlled, the command written, each phase timed; the tick's
        report (on_tick gets it too)."""
        t0 = time.perf_counter()
        fb = self.backend.read()
        t1 = time.perf_counter()
        est = self.core.estimate(fb)
        t2 = time.perf_counter()
        command, report = self.core.control(fb, est)
        t3 = time.perf_counter()
        self.backend.write(command)
        t4 = time.perf_counter()
        self._durations[self.ticks % len(self._durations)] = (t1 - t0, t2 - t1, t3 - t2, t4 - t3)
        self.ticks += 1
        if self.on_tick is not None:
            self.on_tick(report)
        return report

    def run(self, ticks: int | None = None) -> LoopStats:
        """Run `ticks` ticks (None: until stop()); returns the statistics."""
        start = time.perf_counter()
        deadline = start
        done = 0
        self.failure = None
        try:
            while not self._stop.is_set() and (ticks is None or done < ticks):
                self.tick()
                done += 1
                if self.paced:
                    deadline += self.period_s
                    now = time.perf_counter()
                    if now > deadline:
                        skipped = int((now - deadline) // self.period_s) + 1
                        self.missed += skipped
                        deadline += skipped * self.period_s
                    # Sleep most of the way, then spin: sleep() alone overshoots by ~0.1 ms.
                    while (remaining := deadline - time.perf_counter()) > 0:
                        if remaining > 2e-4:
                            time.sleep(remaining - 1.5e-4)
        except BaseException as exc:
            self.failure = exc
            self._disable_all()
            raise
        finally:
            self._wall += time.perf_counter() - start
        return self.stats()

    def _disable_all(self) -> None:
        """After a failed tick: every drive disabled at zero torque, if the backend still takes it."""
        # The tick's exception is the one to report: a backend that fails here too has nothing more to give.
        with contextlib.suppress(Exception):
            self.backend.write(DriveCommand.disabled())

    def start(self, priority: int | None = None) -> None:
        """Run in a background thread until stop(). priority: ask for SCHED_FIFO at this priority (1..99)
        for the loop's thread; `scheduling` then says whether it was granted."""
        if priority is not None and not 1 <= priority <= 99:
            raise ConfigError("priority", priority, "a SCHED_FIFO priority in 1..99")
        self._stop.clear()
        self._thread = threading.Thread(target=self._run_thread, args=(priority,), name="control-loop", daemon=True)
        self._thread.start()

    def _run_thread(self, priority: int | None) -> None:
        if priority is not None:
            self.scheduling = request_fifo(priority)
        self.run()

    def recent_control_s(self, n: int) -> np.ndarray:
        """The estimate + control time (s) of up to the last n ticks (the ring's order; a copy)."""
        rows = min(self.ticks, n, len(self._durations))
        if rows == 0:
            return np.zeros(0)
        end = self.ticks % len(self._durations)
        index = np.arange(end - rows, end) % len(self._durations)
        return self._durations[index, 1] + self._durations[index, 2]

    def stop(self) -> None:
        """End run() after its current tick; a background thread's run is waited for (up to 5 s)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    def stats(self) -> LoopStats:
        """The statistics so far: ticks, missed deadlines, wall time, and each phase's timing over the ticks the ring
        holds."""
        n = min(self.ticks, len(self._durations))
        d = self._durations[:n] if n else np.zeros((1, len(PHASES)))
        phases = {
            name: PhaseTiming(float(np.median(d[:, i])), float(np.percentile(d[:, i], 99)), float(d[:, i].max()))
            for i, name in enumerate(PHASES)
        }
        return LoopStats(self.ticks, self.missed, self.period_s, self._wall, phases)
