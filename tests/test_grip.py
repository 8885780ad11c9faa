"""The operator's grip on the simulated hand: its spring, its refusals and its dead man."""

from __future__ import annotations

import numpy as np
import pytest

from hw_bridge.sim_world import SimWorld
from workstation.errors import WorkstationError
from workstation.grip import DEAD_MAN_S, HandGrip


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def grip():
    world = SimWorld("flat")
    clock = Clock()
    return HandGrip(world, clock=clock), world, clock


def test_a_held_handle_pulls_the_hand_toward_it_capped(grip):
    g, world, _ = grip
    hand = world.hand_position()
    g.hold(hand + np.array([0.05, 0.0, 0.0]))
    g.apply()
    assert g.force[0] == pytest.approx(600.0 * 0.05, rel=0.05) and abs(g.force[1]) < 1.0
    g.hold(hand + np.array([0.5, 0.0, 0.0]))
    g.apply()
    assert np.linalg.norm(g.force) == pytest.approx(60.0)
    body = world.model.site_bodyid[world.hand_site]
    assert world.data.xfrc_applied[body, :3] == pytest.approx(g.force)


def test_updates_that_stop_end_the_pull(grip):
    g, world, clock = grip
    g.hold(world.hand_position() + np.array([0.1, 0.0, 0.0]))
    clock.t += DEAD_MAN_S - 0.01
    g.apply()
    assert g.point is not None and g.force.any()
    clock.t += 0.02
    g.apply()
    assert g.point is None and not g.force.any() and g.released_by_dead_man == 1
    body = world.model.site_bodyid[world.hand_site]
    assert not world.data.xfrc_applied[body].any(), "the force on the hand is gone"


def test_release_ends_the_pull(grip):
    g, world, _ = grip
    g.hold(world.hand_position() + np.array([0.1, 0.0, 0.0]))
    g.apply()
    g.release()
    g.apply()
    assert not g.force.any() and g.released_by_dead_man == 0


def test_the_handle_velocity_is_its_updates_rate_low_passed(grip):
    g, world, clock = grip
    hand = world.hand_position()
    for k in range(50):  # 0.5 m/s along x, updated at 50 Hz
        g.hold(hand + np.array([0.01 * k, 0.0, 0.0]))
        clock.t += 0.02
    assert g._held.velocity[0] == pytest.approx(0.5, rel=0.05)


@pytest.mark.parametrize(
    "point, match",
    [
        ([np.nan, 0.0, 0.0], "3 finite numbers"),
        ([0.0, 0.0], "3 finite numbers"),
        ("up", "3 finite numbers"),
        ([True, 0.0, 0.0], "3 finite numbers"),
        ([5.0, 0.0, 0.9], "from the hand, expected <= 1 m"),
    ],
)
def test_a_bad_handle_is_refused_and_changes_nothing(grip, point, match):
    g, _, _ = grip
    with pytest.raises(WorkstationError, match=match):
        g.hold(point)
    assert g.point is None
