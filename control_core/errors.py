"""The control core's exceptions, under one root."""

from __future__ import annotations


class ControlError(Exception):
    """Root of every error raised by `control_core`."""


class ConfigError(ControlError, ValueError):
    """A goal, gain, mode or setting outside its valid range.

    name: what was set; value: the offending value; valid: what would be accepted.
    """

    def __init__(self, name: str, value: object, valid: str) -> None:
        self.name, self.value, self.valid = name, value, valid
        super().__init__(f"{name} = {value!r}: expected {valid}")


class ShapeError(ControlError, TypeError):
    """An array handed to a kernel (compiled or its numpy reference) of the wrong shape, type or layout.

    name: the argument; got: what was passed; expected: what would be accepted.
    """

    def __init__(self, name: str, got: str, expected: str) -> None:
        self.name, self.got, self.expected = name, got, expected
        super().__init__(f"{name}: {expected} required, got {got}")
