"""The last N values of a per-cycle measurement (latencies, durations), in a preallocated ring.

Recording is one store a cycle (nothing allocated on the 1 kHz path); reading copies the
values out oldest first, so a reader's `values()[-k:]` is the last k cycles.
"""

from __future__ import annotations

import numpy as np


class RecentValues:
    """The last `capacity` floats recorded (`count` in all)."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity {capacity}: expected at least 1")
        self._ring = np.zeros(capacity)
        self.count = 0

    def record(self, value: float) -> None:
        """Store one value, over the oldest once `capacity` are kept."""
        self._ring[self.count % len(self._ring)] = value
        self.count += 1

    def values(self) -> np.ndarray:
        """The recorded values still kept (at most `capacity`), oldest first, as a new array."""
        ring, count = self._ring, self.count
        return ring[:count].copy() if count < len(ring) else np.roll(ring, -(count % len(ring)))
