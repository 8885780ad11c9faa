"""RecentValues: the last N per-cycle values, oldest first."""

from __future__ import annotations

import pytest

from hw_bridge.recent import RecentValues


def test_values_come_oldest_first_before_and_after_the_ring_wraps():
    recent = RecentValues(4)
    assert recent.values().tolist() == []
    for count in range(1, 11):
        recent.record(float(count))
        assert recent.values().tolist() == list(range(max(1, count - 3), count + 1))
    assert recent.count == 10


def test_values_are_a_copy():
    recent = RecentValues(2)
    recent.record(1.0)
    recent.values()[0] = 5.0
    assert recent.values().tolist() == [1.0]


def test_a_capacity_below_one_is_refused():
    with pytest.raises(ValueError, match="capacity 0"):
        RecentValues(0)
