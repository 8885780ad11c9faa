"""Numpy views of a compiled kernel's outputs (control_core/_buffer.hpp's Block).

A kernel object exports its block of doubles read-only by the buffer protocol and
names its slots in `layout` ({name: (offset, rows, cols)}). The views share the
block's memory, so they always show the last call's values (whoever keeps one
across calls copies it), keep the kernel alive and refuse writes.
"""

from __future__ import annotations

import numpy as np


def kernel_views(kernel: object) -> dict[str, np.ndarray]:
    """{name: view}: (rows, cols) for a matrix slot, (rows,) for a column."""
    block = np.frombuffer(kernel, dtype=float)
    return {
        name: block[offset : offset + rows * cols].reshape((rows, cols) if cols > 1 else (rows,))
        for name, (offset, rows, cols) in kernel.layout.items()
    }
