"""The fixed-rate loop: absolute deadlines, overruns skipped and counted, never a burst."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from control_core.backend import Backend, BusFeedback, DriveCommand
from control_core.errors import ConfigError
from control_core.loop import ControlLoop

PERIOD = 0.02  # long enough to be measurable on a loaded 2-core machine


class RecordingBackend(Backend):
    """Counts writes and remembers when each read happened."""

    def __init__(self) -> None:
        self.reads: list[float] = []
        self.writes = 0

    def read(self) -> BusFeedback:
        self.reads.append(time.perf_counter())
        z = np.zeros(12)
        return BusFeedback(0.0, z, z, z, z.astype(bool), z.astype(bool), np.array([1.0, 0, 0, 0]), z[:3], z[:3])

    def write(self, command: DriveCommand) -> None:
        self.writes += 1


class SlowOnceCore:
    """A control core whose third tick overruns by 2.5 periods."""

    def __init__(self) -> None:
        self.ticks = 0

    def estimate(self, fb):
        return None

    def control(self, fb, est):
        self.ticks += 1
        if self.ticks == 3:
            time.sleep(2.5 * PERIOD)
        return DriveCommand(np.zeros(12), np.zeros(12, bool)), None


def test_overrun_skips_missed_deadlines_without_a_burst():
    backend = RecordingBackend()
    loop = ControlLoop(backend, SlowOnceCore(), PERIOD, paced=True)
    stats = loop.run(ticks=8)
    assert stats.ticks == 8 and backend.writes == 8
    assert stats.missed >= 2, "the 2.5-period overrun skipped at least two deadlines"
    gaps = np.diff(backend.reads)
    assert gaps[2] > 2.5 * PERIOD
    # After the overrun the loop waits for the next deadline instead of catching up.
    assert np.all(gaps[3:] > 0.5 * PERIOD), gaps
    assert set(stats.phases) == {"read", "estimate", "control", "write"}
    assert 0 < stats.miss_ratio < 1


def test_unpaced_loop_runs_back_to_back():
    backend = RecordingBackend()
    loop = ControlLoop(backend, SlowOnceCore(), PERIOD, paced=False)
    stats = loop.run(ticks=10)
    assert stats.ticks == 10 and backend.writes == 10
    gaps = np.diff(backend.reads)
    assert gaps[2] > 2.5 * PERIOD, "the third tick's overrun"
    # No tick waits for a deadline, before the overrun or after it: paced, the other 8 gaps would take 8 periods.
    assert np.delete(gaps, 2).sum() < 2 * PERIOD, gaps
    assert stats.missed == 0 and stats.miss_ratio == 0, "an overrun skips no deadline where there are none"
    assert 2.5 * PERIOD < stats.wall_s < 10 * PERIOD
    assert stats.realtime_factor == 10 * PERIOD / stats.wall_s
    # A second run runs its own count of ticks; the statistics cover both runs.
    again = loop.run(ticks=3)
    assert again.ticks == 13 and backend.writes == 13
    assert again.wall_s > stats.wall_s and again.realtime_factor == 13 * PERIOD / again.wall_s


def test_loop_in_a_thread_stops_cleanly():
    backend = RecordingBackend()
    loop = ControlLoop(backend, SlowOnceCore(), PERIOD, paced=True)
    loop.start()
    time.sleep(5 * PERIOD)
    loop.stop()
    n = backend.writes
    time.sleep(3 * PERIOD)
    assert n >= 2 and backend.writes == n, "no tick after stop()"


def test_bad_period_is_refused():
    with pytest.raises(ConfigError, match="period_s"):
        ControlLoop(RecordingBackend(), SlowOnceCore(), 0.0)


class FailingCore(SlowOnceCore):
    """A control core whose third tick raises (a bug, a refused value), its others enable every drive."""

    def control(self, fb, est):
        self.ticks += 1
        if self.ticks == 3:
            raise RuntimeError("tick 3 failed")
        return DriveCommand(np.ones(12), np.ones(12, bool)), None


class CommandRecordingBackend(RecordingBackend):
    def __init__(self) -> None:
        super().__init__()
        self.commands: list[DriveCommand] = []

    def write(self, command: DriveCommand) -> None:
        super().write(command)
        self.commands.append(command)


def test_a_failing_tick_disables_every_drive_and_is_raised():
    backend = CommandRecordingBackend()
    loop = ControlLoop(backend, FailingCore(), PERIOD, paced=False)
    with pytest.raises(RuntimeError, match="tick 3"):
        loop.run(ticks=10)
    assert len(backend.commands) == 3, "two ticks, then the disabling command"
    last = backend.commands[-1]
    assert not last.enable.any() and not last.torque.any()
    assert isinstance(loop.failure, RuntimeError)


def test_a_failing_tick_in_a_thread_disables_every_drive_and_is_kept(monkeypatch):
    monkeypatch.setattr(threading, "excepthook", lambda args: None)  # the test reads it from loop.failure
    backend = CommandRecordingBackend()
    loop = ControlLoop(backend, FailingCore(), PERIOD, paced=True)
    loop.start()
    time.sleep(20 * PERIOD)
    loop.stop()
    assert isinstance(loop.failure, RuntimeError)
    assert len(backend.commands) == 3 and not backend.commands[-1].enable.any()
