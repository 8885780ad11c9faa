"""The constrained, prioritized whole-body controller (no I/O, no UI)."""
