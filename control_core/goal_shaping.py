"""Goal shapers: how a task's goal moves toward its target, so that no target makes the torque jump.

- `glide_step`: one tick's step of a goal toward a target at a bounded speed (straight, in the goal's space).
- `FixedGlide`: a goal that glides to a fixed target after enabling (the COM to the support's middle, the
  posture to the nominal), and costs nothing once there.
- `LedTarget`: the speed at which the hand goal may follow the operator's target. In goal mode a target led
  continuously is followed at up to its own (low-passed) rate times a margin, capped at the hand speed, and
  one that jumps (a click far from the hand) is glided to at the jump speed: the base must drive the whole
  way, and gliding a 0.35 m jump at the hand speed drives it past 0.8 m/s and the stop at the goal tips the
  robot. A guide-mode target is an offset from the base: a jump of it moves the arm, not the base, and goes
  at the hand speed.
"""

from __future__ import annotations

import math

import numpy as np

from control_core.tasks import Task
from control_core.tuning import GoalSettings


def glide_step(goal: np.ndarray, target: np.ndarray, speed: float, dt: float) -> tuple[np.ndarray, float]:
    """(next goal, distance to the target before the step): the target itself (the same array) once within
    speed dt of it, else a step of speed dt toward it."""
    step = target - goal
    dist = math.sqrt(step.dot(step))
    limit = speed * dt
    return (target if dist <= limit else goal + step * (limit / dist)), dist


class FixedGlide:
    """A task's goal gliding to a fixed target at `speed` (the goal's units per s); idle once it is on it."""

    def __init__(self, task: Task, target: np.ndarray, speed: float) -> None:
        self.task, self.target, self.speed = task, target, speed
        # The goal array set on the target: any other setting of the goal replaces the array, so identity tells
        # whether the goal is still on its target (nothing to compute) or has moved since.
        self._arrived: np.ndarray | None = None

    def step(self, dt: float) -> None:
        """One tick's glide."""
        task = self.task
        if task.goal is self._arrived:
            return
        goal, dist = glide_step(task.goal, self.target, self.speed, dt)
        if dist > 0.0:
            task.set_goal(goal)
        if goal is self.target:
            self._arrived = task.goal


class LedTarget:
    """The hand goal's speed toward the operator's target, tick by tick (the module says how)."""

    def __init__(self, settings: GoalSettings, dt: float) -> None:
        self.settings, self.dt = settings, dt
        self._last: np.ndarray | None = None  # the target of the last tick
        self._rate = 0.0  # its rate, m/s, low-passed
        self._weight = 1.0 - math.exp(-dt / settings.target_rate_tau_s)

    def speed(self, target: np.ndarray, led_by_hand: bool, restart: bool) -> float:
        """How fast (m/s) the hand goal may move toward `target` this tick. led_by_hand: guide mode; restart:
        the hand task just changed, so the target counts as a jump."""
        s = self.settings
        last, self._last = self._last, target
        if led_by_hand:
            return s.hand_speed
        if last is None or restart:
            return s.jump_speed
        move = target - last
        distance = math.sqrt(move @ move)
        if distance > s.jump_distance:
            self._rate = 0.0
        else:
            self._rate += self._weight * (distance / self.dt - self._rate)
        return min(s.hand_speed, max(s.jump_speed, s.target_rate_margin * self._rate))
