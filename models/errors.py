"""The models package's exceptions, under one root."""

from __future__ import annotations


class ModelError(Exception):
    """Root of every error raised by `models`."""


class ParameterError(ModelError, ValueError):
    """A parameter is missing or out of its valid range.

    key: dotted location in the parameters file; value: what was found (None if
    missing); valid: what would have been accepted.
    """

    def __init__(self, key: str, value: object, valid: str) -> None:
        self.key, self.value, self.valid = key, value, valid
        super().__init__(f"{key} = {value!r}: expected {valid}")


class UnknownSceneError(ModelError, KeyError):
    """A scene name that models does not ship."""

    def __init__(self, name: str, known: tuple[str, ...]) -> None:
        self.name, self.known = name, known
        super().__init__(f"scene {name!r}: expected one of {', '.join(known)}")

    def __str__(self) -> str:  # KeyError would quote the whole message
        return self.args[0]
